#!/usr/bin/env bash
# `make faults`: the fault suites on the running process sets (every process kind killed and hung,
# on the simulator set and on the robot set over the device emulators) and the property tests with
# more cases, then docs/faults.md from what the suites measured on this machine.
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/faults
rm -rf "$out"
mkdir -p "$out"
start=$(date +%s)
# One suite at a time: each drives a whole process set and measures in milliseconds.
MS3L_FAULTS_OUT="$PWD/$out" cargo test --release --locked -p ms3l --test system -- \
  faults:: --include-ignored --test-threads 1
PROPTEST_CASES="${FAULTS_CASES:-2000}" cargo test --release --locked --workspace --lib -- properties
took=$(( $(date +%s) - start ))
cpu=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//')
{
  echo "# The fault suite, as measured"
  echo
  echo "Written by \`make faults\` ($(date -u +%Y-%m-%d), $(nproc) cores, ${cpu:-unknown CPU}; the whole"
  echo "run took $((took / 60)) min $((took % 60)) s). Each row is one fault on the running set,"
  echo "injected while it drives; the times count from the fault. *New process started*: the"
  echo "launcher had a replacement running (at once for an exit, after the heartbeat timeout for a"
  echo "hang, plus the backoff). *Beating*: the replacement beat on \`health/heartbeat\`."
  echo "*Everything flowing*: every topic of the set was published again after it (camera frames,"
  echo "\`base/state\`, \`base/cmd\`, \`policy/decision\`, and the process's own status). The last"
  echo "column is where the control path broke: from the last \`base/cmd\` (or, for the driver,"
  echo "the fault) to the first zero Drive Direct the Create 2 executed (the emulator's own report)"
  echo "or, in simulation, the first \`base/state\` asking for zero; and whether the base stayed still"
  echo "until commands came back. What each row means and the tests are in"
  echo "[reliability.md](reliability.md)."
  echo
  for f in "$out"/*.md; do cat "$f"; echo; done
} > docs/faults.md
echo "docs/faults.md written (${took} s)"
