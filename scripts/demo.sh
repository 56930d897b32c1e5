#!/usr/bin/env bash
# `make demo`: the most complete real thing ms3l runs today. The simulated robot learns from one
# demonstration: the expert drives the hallway once each way (D_n⁰, D_r), both networks are trained
# on it (`quick` preset), then the networks drive on their own and one self-supervised MS3L episode
# records what the recording policy keeps, labelled by the sensor policy. Around it: snapshots of
# every scene, the baselines, the simulator publishing over iceoryx2, and the benchmarks.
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

echo "== baselines, 250 s (travelled m, time to first collision, collisions)"
for scene in hallway hallway-busy classroom; do
  printf 'expert  %-13s ' "$scene"; "$bin/ms3l" sim episode --mode teleop --scene "$scene" --seed 1
  printf 'sensor  %-13s ' "$scene"; "$bin/ms3l" sim episode --mode sensor --preset code --scene "$scene" --seed 1
done

echo "== learning from one demonstration ($out/learn/)"
learn="$out/learn"
rm -rf "$learn"
echo "-- the expert drives 90 s forward (D_n0) and 45 s the other way (D_r), recorded as MCAP"
printf 'D_n0    %-13s ' hallway; "$bin/ms3l" sim episode --mode teleop --scene hallway --seed 1 --seconds 90 --record "$learn/dn0"
printf 'D_r     %-13s ' hallway; "$bin/ms3l" sim episode --mode teleop --scene hallway --seed 2 --seconds 45 --reverse --record "$learn/dr"
echo "-- training pi_n on D_n0, then pi_r on D_r with labels from the new pi_n (quick preset)"
"$bin/ms3l" train --preset quick --data "$learn/dn0" --record-data "$learn/dr" --out "$learn/model-0"
echo "-- the networks drive the hallway alone for 60 s"
printf 'nav     %-13s ' hallway; "$bin/ms3l" sim episode --mode autonomous --scene hallway --seed 3 --seconds 60 --model "$learn/model-0"
echo "-- one self-supervised episode (60 s): pi_n drives, pi_r gates (beta 0.5, one of the paper's"
echo "   ablation values: a head trained on 45 s of data is not confident enough for 0.99), pi_s labels"
printf 'ms3l    %-13s ' hallway; "$bin/ms3l" sim episode --mode self_supervised --preset quick --beta 0.5 --scene hallway --seed 4 --seconds 60 --model "$learn/model-0" --record "$learn/dn1"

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

echo "== ms3l bench inference (Rust against PyTorch eager, same network and threads)"
"$bin/ms3l" bench inference --arch code
