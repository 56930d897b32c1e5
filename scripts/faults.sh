#!/usr/bin/env bash
# `make faults` (scripts/faults.sh): the fault suites on the running process sets (every process
# kind killed and hung, on the simulator set and on the robot set over the device emulators; a
# trainer killed mid-training; a disk that fills), the property tests with more cases and a
# 10-minute soak, then docs/faults.md from what was measured on this machine.
# `make soak` (scripts/faults.sh soak): the 30-minute soak alone, its table into docs/faults.md.
# `scripts/faults.sh table`: only rewrite docs/faults.md from the tables the last runs left.
set -euo pipefail
cd "$(dirname "$0")/.."
out=target/faults
mkdir -p "$out"
start=$(date +%s)
export MS3L_FAULTS_OUT="$PWD/$out"
if [ "${1:-faults}" = table ]; then
  :  # only rewrite docs/faults.md from what the last runs left in target/faults
elif [ "${1:-faults}" = soak ]; then
  MS3L_SOAK_S="${MS3L_SOAK_S:-1800}" cargo test --release --locked -p ms3l --test system -- \
    soak_ --include-ignored --nocapture
else
  find "$out" -name '*.md' ! -name soak.md -delete
  # One suite at a time: each drives a whole process set and measures in milliseconds.
  cargo test --release --locked -p ms3l --test system -- faults inference_refuses \
    a_recorder_killed a_hung_or_killed a_launch_with_too_little --skip soak_ --include-ignored \
    --test-threads 1
  PROPTEST_CASES="${FAULTS_CASES:-2000}" cargo test --release --locked --workspace --lib -- properties
  MS3L_SOAK_S="${MS3L_SOAK_S:-600}" cargo test --release --locked -p ms3l --test system -- \
    soak_ --include-ignored --nocapture
fi
took=$(( $(date +%s) - start ))
cpu=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//' || true)
{
  echo "# The fault suite, as measured"
  echo
  others=$(find "$out" -name '*.md' ! -name soak.md | wc -l)
  if [ "${1:-faults}" = table ]; then
    echo "The tables of the last \`make faults\` and \`make soak\` on this machine ($(date -u +%Y-%m-%d),"
    echo "$(nproc) cores, ${cpu:-unknown CPU}). Each row"
  elif [ "${1:-faults}" = soak ] && [ "$others" -eq 0 ]; then
    echo "Written by \`make soak\` ($(date -u +%Y-%m-%d), $(nproc) cores, ${cpu:-unknown CPU}; that"
    echo "run took $((took / 60)) min $((took % 60)) s); run \`make faults\` for the fault tables. Each row"
  elif [ "${1:-faults}" = soak ]; then
    echo "The soak table was written by \`make soak\` ($(date -u +%Y-%m-%d), $(nproc) cores, ${cpu:-unknown CPU},"
    echo "$((took / 60)) min $((took % 60)) s); the other tables by the last \`make faults\` on this machine. Each row"
  else
    echo "Written by \`make faults\` ($(date -u +%Y-%m-%d), $(nproc) cores, ${cpu:-unknown CPU}; that"
    echo "run took $((took / 60)) min $((took % 60)) s). Each row"
  fi
  echo "of the fault tables is one fault on the running set,"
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
