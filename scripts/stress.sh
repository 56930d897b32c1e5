#!/usr/bin/env bash
# The system suite (the process-set tests of `cargo test --test system`) run N times back to back
# with a CPU hog beside it (busy loops at normal priority; two on a 2-core machine take every
# core), then a table of passes per test. A test that fails here fails at random on a loaded CI
# machine or robot computer: each such failure is a defect to find (docs/reliability.md).
#   scripts/stress.sh [runs] [hogs]        (make stress STRESS_RUNS=5)
# The suite is built once and its binary run directly (from cli/, as cargo runs it), so editing
# the sources meanwhile changes nothing. Writes target/stress/run-<i>.log and target/stress/table.md.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-5}
hogs=${2:-2}
out=target/stress
mkdir -p "$out"
rm -f "$out"/run-*.log "$out"/table.md

exe=$(cargo test --release --locked --workspace --test system --no-run --message-format=json 2>/dev/null |
  python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "system":
        print(m["executable"])')
[ -x "$exe" ] || { echo "stress: no system test binary built"; exit 1; }

hog_pids=()
stop_hogs() { for p in "${hog_pids[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap stop_hogs EXIT
for _ in $(seq "$hogs"); do
  ( while :; do :; done ) &
  hog_pids+=($!)
done
echo "stress: $runs run(s) of $exe beside $hogs busy loop(s) on $(nproc) core(s)"

start=$SECONDS
for i in $(seq "$runs"); do
  t0=$SECONDS
  set +e
  (cd cli && "$exe") > "$out/run-$i.log" 2>&1
  rc=$?
  set -e
  passed=$(grep -c -E '^test .* \.\.\. ok$' "$out/run-$i.log" || true)
  failed=$(grep -E '^test .* \.\.\. FAILED$' "$out/run-$i.log" | sed -E 's/^test (.*) \.\.\. FAILED$/\1/' | tr '\n' ' ' || true)
  echo "run $i: exit $rc, $passed passed, $((SECONDS - t0)) s${failed:+, failed: $failed}"
done
echo "stress: $((SECONDS - start)) s in all"

# One row per test: passes out of runs, and the runs it failed in.
python3 - "$out" "$runs" "$hogs" <<'PY'
import re, sys, pathlib
out, runs, hogs = pathlib.Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
results = {}
for i in range(1, runs + 1):
    for line in (out / f"run-{i}.log").read_text(errors="replace").splitlines():
        m = re.match(r"^test (\S+) \.\.\. (ok|FAILED)$", line)
        if m:
            results.setdefault(m.group(1), {})[i] = m.group(2) == "ok"
rows = [f"| test | passed (of {runs}, {hogs} busy loops beside) | failed in runs |", "|---|---|---|"]
for name in sorted(results):
    r = results[name]
    fails = [str(i) for i in sorted(r) if not r[i]]
    rows.append(f"| `{name}` | {sum(r.values())}/{len(r)} | {', '.join(fails) or '—'} |")
table = "\n".join(rows) + "\n"
(out / "table.md").write_text(table)
print(table, end="")
bad = any(not all(r.values()) or len(r) < runs for r in results.values())
sys.exit(1 if bad or not results else 0)
PY
