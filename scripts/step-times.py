#!/usr/bin/env python3
"""Where an `ms3l experiment` run's time went: seconds per kind of step, per seed, from the
stored step records (`<run>/steps/seed-S/**.json`), and for evaluations the frames simulated.

    scripts/step-times.py runs/experiment-paper-cpu
"""
import glob
import json
import os
import sys
from collections import defaultdict


def trials_of(output):
    if isinstance(output, dict):
        if "trials" in output:
            return output["trials"]
        for v in output.values():
            t = trials_of(v)
            if t is not None:
                return t
    return None


def kind_of(name):
    leaf = name.split("/")[-1]
    if "/final/" in name:
        return "final " + leaf.split("-")[0]
    for k in ("collect", "heldout", "train", "eval", "iter"):
        if leaf.startswith(k):
            return k
    return leaf


def main(run):
    seeds = sorted(glob.glob(os.path.join(run, "steps", "seed-*")))
    for seed_dir in seeds:
        kinds = defaultdict(lambda: [0, 0.0, 0])
        for f in glob.glob(os.path.join(seed_dir, "**", "*.json"), recursive=True):
            d = json.load(open(f))
            name = os.path.relpath(f, os.path.join(run, "steps"))[:-5]
            k = kinds[kind_of(name)]
            k[0] += 1
            k[1] += d.get("wall_s", 0.0)
            trials = trials_of(d.get("output"))
            if trials:
                k[2] += sum(t.get("frames", 0) for t in trials)
            else:
                out = d.get("output", {})
                k[2] += out.get("frames", 0) if isinstance(out, dict) else 0
        total = sum(v[1] for v in kinds.values())
        print(f"{os.path.basename(seed_dir)}: {total / 60:.1f} min in {sum(v[0] for v in kinds.values())} steps")
        print("  kind              steps   seconds   share   frames   frames/s")
        for k, (n, s, fr) in sorted(kinds.items(), key=lambda kv: -kv[1][1]):
            rate = f"{fr / s:8.0f}" if fr and s else "       –"
            print(f"  {k:<16} {n:6d} {s:9.1f} {100 * s / total:6.1f} % {fr:8d} {rate}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
