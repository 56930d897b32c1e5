#!/usr/bin/env bash
# `make demo`: the simulated robot learns through the whole process set (launch/train.toml):
# the simulator, real-time inference, the recorder, the background trainer, the visualizer and the
# protocol executor, all separate processes over iceoryx2 shared memory. The simulated operator
# demonstrates the hallway once (D_n0) and drives it reversed (D_r); the trainer trains both
# networks (quick preset); the networks are evaluated, drive one self-supervised iteration that
# π_r gates and π_s labels, are retrained with inference hot-reloading the new weights, and are
# evaluated again. Benchmarks are `make bench`.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=./target/release
run="runs/demo-$(date +%Y%m%d-%H%M%S)"
cat <<MSG
== ms3l demo: the MS3L loop live, through the process set (about 8 minutes on two cores)
   run folder: $run (datasets/, models/, logs/, summary.md)
   watch it live: Foxglove (or a recent Lichtblick) -> Open connection -> Foxglove WebSocket ->
   ws://127.0.0.1:8765, then Layouts -> Import from file -> launch/foxglove-layout.json
MSG
"$bin/ms3l" launch launch/train.toml --run-dir "$run"
echo
echo "== done: $run/summary.md; the datasets are MCAP files Foxglove opens: $run/datasets/"
