#!/usr/bin/python3
"""The recall probe: how long the state remembers the first frames, per rule. Each rule streams one held-out sequence
through `afg query`, which after every k-th frame reads the state through the ground-truth cameras of the first n
frames (CUT3R's ray-map query: nothing is written, so the run is the rule's ordinary run). Each view is scored against
the renderer's depth of that frame (ground_truth.py's files):

  depth abs-rel   mean |s·d − g| / g over pixels with ground truth, s = median(g) / median(d) per view
  accuracy        median distance of a view point (s·d back-projected with the renderer's intrinsics) to the nearest
                  ground-truth point of that frame, over the room height (train/reconstruction_metrics.py's measure)
  completeness    the other way
averaged over the n cameras, at each query time; beside them the same scores of a constant depth (what a view that
holds nothing of the frame gets). Writes DIR/recall.json ({rule: [{frame, abs_rel, accuracy,
completeness}]}) and DIR/recall.csv.

  recall_probe.py --afg BIN --model DIR --gt GT_DIR --spec SPEC --rule NAME=SPEC ... --every K --first N --out DIR
"""

import argparse
import json
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "train"))
import families  # noqa: E402
from reconstruction_metrics import nearest_distances  # noqa: E402


def intrinsics(spec, width, height):
    """The renderer's pinhole: fx = fy = W/2 / tan(fov/2), principal point (W/2, H/2), pixel centres at x + 0.5."""
    keys = dict(kv.split("=", 1) for kv in spec.split(",")[1:] if "=" in kv)
    f = 0.5 * width / np.tan(np.radians(float(keys.get("fov", 60.0))) / 2)
    return f, width / 2, height / 2


def backproject(depth, f, cx, cy, stride=2):
    """Camera-frame points of the pixels with depth > 0 (every stride-th pixel)."""
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(0, W, stride) + 0.5, np.arange(0, H, stride) + 0.5)
    d = depth[::stride, ::stride]
    m = (d > 0) & np.isfinite(d)
    return np.stack([(u[m] - cx) / f * d[m], (v[m] - cy) / f * d[m], d[m]], 1)


def score(pred, gt, f, cx, cy, room):
    v = (gt > 0) & np.isfinite(pred) & (pred > 0)
    if v.sum() < 10:
        return None
    s = np.median(gt[v]) / np.median(pred[v])
    abs_rel = float(np.mean(np.abs(s * pred[v] - gt[v]) / gt[v]))
    a, b = backproject(np.where(v, s * pred, 0), f, cx, cy), backproject(gt, f, cx, cy)
    return {"abs_rel": abs_rel, "accuracy": float(np.median(nearest_distances(a, b))) / room,
            "completeness": float(np.median(nearest_distances(b, a))) / room}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rule", action="append", required=True, help="NAME=SPEC (repeatable)")
    ap.add_argument("--afg", required=True)
    ap.add_argument("--every", type=int, default=10, help="query after every k-th frame")
    ap.add_argument("--model", required=True)
    ap.add_argument("--first", type=int, default=3, help="cameras of the first n frames")
    ap.add_argument("--gt", required=True, help="ground_truth.py's folder of the sequence")
    ap.add_argument("--frames", type=int, default=0, help="stream this many frames (0: the whole sequence)")
    ap.add_argument("--spec", required=True, help="the synthetic input spec (with its seed)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    keys = ",".join(kv for kv in a.spec.split(",")[1:] if not kv.startswith(("frames=", "size=", "static=", "seed=")))
    room = families.room_height(keys)
    gt = [np.load(os.path.join(a.gt, "depth", f"{i:06d}.npy")) for i in range(a.first)]
    H, W = gt[0].shape
    f, cx, cy = intrinsics(a.spec, W, H)
    result = {}
    for item in a.rule:
        name, spec = item.split("=", 1)
        out = os.path.join(a.out, name)
        cmd = [a.afg, "query", "--model", a.model, "--input", a.spec, "--rule", spec, "--every", str(a.every),
               "--threads", "1", "--no-ply", "--out", out]
        if a.frames:
            cmd += ["--max-frames", str(a.frames)]
        for i in range(a.first):
            cmd += ["--camera", f"gt:{i}"]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        rows = {}
        for line in open(os.path.join(out, "queries.csv")).read().split("\n")[1:]:
            if not line:
                continue
            t, cam, path = line.split(",")[:3]
            i = int(cam[2:])
            s = score(np.load(os.path.join(out, path.replace(".png", ".npy"))), gt[i], f, cx, cy, room)
            if s is not None:
                rows.setdefault(int(t), []).append(s)
        result[name] = [{"frame": t, **{k: float(np.mean([r[k] for r in rs])) for k in rs[0]}, "views": len(rs)}
                        for t, rs in sorted(rows.items())]
    # the floor of knowing nothing: one constant depth per view, scored the same way
    flat = [score(np.ones_like(g), g, f, cx, cy, room) for g in gt]
    constant = {k: float(np.mean([s[k] for s in flat])) for k in flat[0]}
    with open(os.path.join(a.out, "recall.json"), "w") as fh:
        json.dump({"spec": a.spec, "every": a.every, "first": a.first, "rules": result, "constant_depth": constant},
                  fh, indent=1)
    with open(os.path.join(a.out, "recall.csv"), "w") as fh:
        fh.write("rule,frame,abs_rel,accuracy,completeness,views\n")
        for name, rs in result.items():
            for r in rs:
                fh.write(f"{name},{r['frame']},{r['abs_rel']:.6g},{r['accuracy']:.6g},{r['completeness']:.6g},"
                         f"{r['views']}\n")


if __name__ == "__main__":
    main()
