#!/usr/bin/env python3
"""A reference for the held-out skill ratio that learns nothing: each held-out frame gets the mean
label of its k nearest demonstration frames in pixel space (grey, averaged down to 16×16, each
image standardised). It says how much of the operator's label the images carry for a method that
can only recognise places it has seen. Reads the run folders of `ms3l experiment` with the
official `mcap` reader:

    scripts/heldout-knn.py runs/lever-quick [--k 10] [--grid 16]

Scores as the experiment does: the operator's idle frames (label (0, 0)) left out, the ratio of
MSE (half the squared error of (v, omega)) to the mean label's, per part and the mean of the parts.
"""
import argparse
import glob
import json
import os
import sys

import numpy as np
from mcap.reader import make_reader

IMAGE_TOPIC, SAMPLE_TOPIC = "/camera/image", "/ms3l/sample"


def raw_image(data):
    """foxglove.RawImage protobuf: width (field 2, fixed32), height (3), encoding (4), data (6)."""
    fields, i = {}, 0
    while i < len(data):
        key, i = varint(data, i)
        num, kind = key >> 3, key & 7
        if kind == 0:
            fields[num], i = varint(data, i)
        elif kind == 2:
            n, i = varint(data, i)
            fields[num] = data[i:i + n]
            i += n
        elif kind == 5:
            fields[num] = int.from_bytes(data[i:i + 4], "little")
            i += 4
        elif kind == 1:
            i += 8
        else:
            raise ValueError(f"protobuf wire type {kind} at byte {i}")
    w, h = fields[2], fields[3]
    if bytes(fields[4]) != b"rgb8":
        raise ValueError(f"encoding {bytes(fields[4])!r}, expected rgb8")
    return np.frombuffer(fields[6], np.uint8)[: w * h * 3].reshape(h, w, 3)


def varint(data, i):
    shift = value = 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7


def load(folder, grid):
    feats, labels = [], []
    for path in sorted(glob.glob(os.path.join(folder, "episode-*.mcap"))):
        images, samples = [], []
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(topics=[IMAGE_TOPIC, SAMPLE_TOPIC]):
                if channel.topic == IMAGE_TOPIC:
                    images.append(raw_image(message.data))
                else:
                    samples.append(json.loads(message.data)["label"])
        for img, label in zip(images, samples):
            if label[0] == 0 and label[1] == 0:
                continue  # the operator idle: no decision
            g = img.astype(np.float32).mean(-1)
            h, w = g.shape
            g = g[: h - h % grid, : w - w % grid].reshape(grid, h // grid, grid, w // grid).mean((1, 3))
            g = g.ravel()
            feats.append((g - g.mean()) / (g.std() + 1e-6))
            labels.append(label)
    return np.array(feats, np.float32), np.array(labels, np.float32)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--grid", type=int, default=16)
    a = ap.parse_args()
    print("| run | seed | seen | reversed | unseen | mean of parts |")
    print("|---|---|---|---|---|---|")
    for run in a.runs:
        for seed_dir in sorted(glob.glob(os.path.join(run, "seed-*"))):
            demo = os.path.join(seed_dir, "ms3l", "datasets", "dn-0000")
            if not os.path.isdir(demo):
                continue
            x, y = load(demo, a.grid)
            mean = y.mean(0)
            scores = []
            for part in ["seen", "reversed", "unseen"]:
                xh, yh = load(os.path.join(seed_dir, "heldout", part), a.grid)
                d = (xh**2).sum(1)[:, None] - 2 * xh @ x.T + (x**2).sum(1)[None]
                pred = y[np.argsort(d, 1)[:, : a.k]].mean(1)
                scores.append(((pred - yh) ** 2).mean() / ((mean - yh) ** 2).mean())
            cells = " | ".join(f"{s:.2f}" for s in scores)
            print(f"| {os.path.basename(run.rstrip('/'))} | {seed_dir[-1]} | {cells} | {np.mean(scores):.2f} |")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
