#!/usr/bin/env bash
# Which built binaries link libtorch, read from their ELF dynamic sections (readelf -d): only the
# ones that run a net may. The recorder, replay, the simulator, the visualizer, the ROS 2 bridge and every driver
# must not (they start fast, stay small on the robot, and never load CUDA); inference, the trainer
# and the CLI must (a positive control, so a broken check cannot pass by reading nothing).
set -euo pipefail
bin=${1:-target/release}
without=(ms3l-recorder ms3l-replay ms3l-sim ms3l-visualizer ms3l-protocol ms3l-ros2 ms3l-uplink
         ms3l-base ms3l-camera ms3l-ultrasonic ms3l-teleop ms3l-create2-emu ms3l-ultrasonic-emu)
with=(ms3l-inference ms3l-trainer ms3l)
links_torch() {
  [ -x "$bin/$1" ] || { echo "check-links: $bin/$1 is not built" >&2; exit 1; }
  readelf -d "$bin/$1" | grep -E 'NEEDED' | grep -qE 'lib(torch|c10)[^ ]*\.so'
}
bad=0
for b in "${without[@]}"; do
  if links_torch "$b"; then echo "check-links: $b links libtorch" >&2; bad=1; fi
done
for b in "${with[@]}"; do
  if ! links_torch "$b"; then echo "check-links: $b does not link libtorch (the check reads nothing?)" >&2; bad=1; fi
done
[ "$bad" = 0 ] && echo "check-links: libtorch only in ${with[*]} (${#without[@]} binaries without it)"
exit "$bad"
