#!/usr/bin/env bash
# `make demo`: the most complete real thing ms3l runs today. The simulated robot, driven by the
# simulated expert, publishing every sensor topic through iceoryx2 while a consumer measures them;
# snapshots of every scene; the expert's skill; the simulator and transport benchmarks.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=./target/release
out=runs/demo
mkdir -p "$out"

echo "== ms3l doctor"
"$bin/ms3l" doctor || true

echo "== snapshots (left, right, depth, map) -> $out/<scene>/"
for scene in hallway hallway-busy classroom atrium; do
  "$bin/ms3l" sim snapshot --scene "$scene" --seed 1 --steps 90 --out "$out/$scene"
done

echo "== baselines, 250 s per scene (travelled m, time to first collision, collisions)"
for scene in hallway hallway-busy classroom atrium; do
  printf 'expert  %-13s ' "$scene"; "$bin/ms3l" sim episode --driver expert --scene "$scene" --seed 1
done
printf 'expert  %-13s ' "hallway+noise"; "$bin/ms3l" sim episode --driver expert --scene hallway --seed 1 --omega-noise
for scene in hallway hallway-busy classroom; do
  printf 'sensor  %-13s ' "$scene"; "$bin/ms3l" sim episode --driver sensor --preset code --scene "$scene" --seed 1
done

echo "== the simulator as a process: 10 s at 30 fps over iceoryx2, measured by a consumer"
export MS3L_IPC_PREFIX="ms3l_demo_$$_"
RUST_LOG=warn "$bin/ms3l-sim" --realtime --drive expert --scene hallway-busy --frames 300 > "$out/sim-metrics.json" &
sim=$!
sleep 0.5
"$bin/ms3l" ipc hz --seconds 8
wait "$sim"
echo "episode: $(cat "$out/sim-metrics.json")"

echo "== ms3l sim bench (one core)"
"$bin/ms3l" sim bench

echo "== ms3l bench ipc (two processes; iceoryx2 zero-copy against a Unix socket)"
"$bin/ms3l" bench ipc
