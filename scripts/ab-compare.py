#!/usr/bin/env python3
"""Paired A/B of two experiment folders on the same seeds: per seed, a line's held-out skill
(all parts) after its last training and its hallway distance after the last iteration, read
from the stored steps (so a run still under way compares the seeds it has finished).

    scripts/ab-compare.py RUN_A RUN_B [--line ms3l] [--iteration 4]
"""
import argparse
import json
import math
import pathlib
import statistics

T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def step(run, seed, name):
    path = pathlib.Path(run) / "steps" / f"seed-{seed}" / f"{name}.json"
    return json.loads(path.read_text())["output"] if path.is_file() else None


def endpoints(run, seed, line, k):
    train, ev = step(run, seed, f"{line}/train-{k}"), step(run, seed, f"{line}/eval-{k}")
    if train is None or ev is None:
        return None
    skill = next(h["score"]["skill"] for h in train["heldout"] if h["part"] == "all")
    trials = ev["trials"]
    distance = sum(t["distance_to_first_collision_m"] for t in trials) / len(trials)
    return skill, distance


def paired(diffs):
    mean = statistics.mean(diffs)
    if len(diffs) < 2:
        return mean, -math.inf, math.inf
    half = T975[len(diffs) - 1] * statistics.stdev(diffs) / math.sqrt(len(diffs))
    return mean, mean - half, mean + half


def main():
    p = argparse.ArgumentParser()
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--line", default="ms3l")
    p.add_argument("--iteration", type=int, default=4)
    args = p.parse_args()
    rows = []
    for seed in range(100):
        a = endpoints(args.a, seed, args.line, args.iteration)
        b = endpoints(args.b, seed, args.line, args.iteration)
        if a is None or b is None:
            break
        rows.append((seed, a, b))
    print(f"| seed | held-out skill, A | B | B − A | hallway m, A | B | B − A |")
    print("|---|---|---|---|---|---|---|")
    for seed, (sa, da), (sb, db) in rows:
        print(f"| {seed} | {sa:.3f} | {sb:.3f} | {sb - sa:+.3f} | {da:.1f} | {db:.1f} | {db - da:+.1f} |")
    if rows:
        for name, i in (("held-out skill", 0), ("hallway distance (m)", 1)):
            d, lo, hi = paired([r[2][i] - r[1][i] for r in rows])
            print(f"\n{name}: B − A {d:+.3f}, 95 % CI [{lo:+.3f}, {hi:+.3f}] over {len(rows)} seed(s)")


if __name__ == "__main__":
    main()
