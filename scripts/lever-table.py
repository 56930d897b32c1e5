#!/usr/bin/env python3
"""The lever table of docs/levers.md from `ms3l experiment --pretrain-only` run folders.

Usage: scripts/lever-table.py RUN_DIR [RUN_DIR ...]

Per run folder (one lever, several seeds): π_θn⁰'s skill ratio on the whole held-out set (the
mean of its parts) and on each part, the same for ω alone, the turn agreement (balanced over left
and right turns), and its distance to the first collision in the hallway
(the mean of the seed's trials), each as the mean over seeds ± the half-width of the 95 % t
interval over seeds, and how far along the route that was. Reads only the stored steps (steps/seed-S/ms3l/{train,eval}-0.json).
"""
import json
import math
import sys
from pathlib import Path

PARTS = ["seen", "reversed", "unseen"]
T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228]


def summary(values):
    n = len(values)
    if n == 0:
        return "–"
    mean = sum(values) / n
    if n < 2:
        return f"{mean:.3g}"
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = T975[min(n - 2, len(T975) - 1)] * sd / math.sqrt(n)
    return f"{mean:.3g} ± {half:.2g}"


def lever(run: Path):
    seeds = sorted(p for p in (run / "steps").glob("seed-*") if p.is_dir())
    cols = {"skill": [], "omega": [], "turn": [], "distance": [], "progress": [], "seconds": []}
    cols.update({part: [] for part in PARTS})
    for s in seeds:
        train, ev = s / "ms3l" / "train-0.json", s / "ms3l" / "eval-0.json"
        if not (train.is_file() and ev.is_file()):
            continue
        t = json.loads(train.read_text())
        e = json.loads(ev.read_text())["output"]
        parts = {h["part"]: h["score"] for h in t["output"]["heldout"]}
        score = parts["all"]
        for part in PARTS:
            cols[part].append(parts[part]["skill"])
        cols["skill"].append(score["skill"])
        cols["omega"].append(score["omega_skill"])
        cols["turn"].append(score["turn_sign_agreement"])
        cols["distance"].append(e["distance_to_first_collision_m"]["mean"])
        # Progress along the route: absent from runs stored before it was measured.
        if e.get("progress_to_first_collision_m"):
            cols["progress"].append(e["progress_to_first_collision_m"]["mean"])
        cols["seconds"].append(t["wall_s"])
    return len(cols["skill"]), cols


def main():
    print(
        "| lever | seeds | skill ratio | seen | reversed | unseen | ω skill ratio | turn agreement "
        "| hallway distance (m) | along the route (m) | training s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for arg in sys.argv[1:]:
        run = Path(arg)
        n, c = lever(run)
        print(
            f"| `{run.name}` | {n} | {summary(c['skill'])} | "
            + " | ".join(summary(c[part]) for part in PARTS)
            + f" | {summary(c['omega'])} | "
            f"{summary(c['turn'])} | {summary(c['distance'])} | {summary(c['progress'])} | "
            f"{summary(c['seconds'])} |"
        )


if __name__ == "__main__":
    main()
