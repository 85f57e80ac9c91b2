#!/usr/bin/python3
"""One cell of the experiment matrix: `afg run` of one rule (and reset interval) over one held-out sequence, then
every length's metrics from that one run (the model is causal: the first L frames of a run are a run of L frames).

  per length L   ATE RMSE after Sim(3) alignment (`afg eval traj`) of the first L poses; depth abs-rel and δ < 1.25
                 (`afg eval depth --align median`) of the first L depth maps
  α              mean α over the static frames and over the moving ones; Spearman's rank correlation of α_t with the
                 camera's motion since frame t-1 (translation; rotation)
  β              the run's per-frame β means: their mean, their standard deviation over frames, and the mean
                 within-frame standard deviation over tokens (the paper's β-constancy statistics)

  evaluate_run.py --afg BIN --model DIR --gt GT_DIR --spec SPEC --rule SPEC --reset R --lengths 100,500 --out M.json
The run's folder (next to M.json) keeps trajectory.txt, gates.csv and summary.json; its depth maps are deleted once
evaluated.
"""

import argparse
import json
import os
import shutil
import subprocess
import tempfile
import time

import numpy as np


def afg_json(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr.strip()}")
    return json.loads(r.stdout)


def ranks(x):
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x))
    r[order] = np.arange(len(x))
    # average ranks of ties
    _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.bincount(inv, weights=r)
    return (sums / counts)[inv]


def spearman(a, b):
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(np.corrcoef(ranks(a), ranks(b))[0, 1])


def prefix_files(lines, n, path):
    with open(path, "w") as f:
        f.writelines(lines[:n])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--afg", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--gt", required=True, help="folder written by ground_truth.py")
    ap.add_argument("--spec", required=True, help="the synthetic input spec, seed included")
    ap.add_argument("--rule", required=True)
    ap.add_argument("--reset", type=int, default=0)
    ap.add_argument("--lengths", required=True)
    ap.add_argument("--out", required=True, help="metrics JSON")
    a = ap.parse_args()
    lengths = [int(x) for x in a.lengths.split(",")]
    run_dir = os.path.splitext(a.out)[0] + ".run"
    t0 = time.time()
    cmd = [a.afg, "run", "--model", a.model, "--input", a.spec, "--rule", a.rule, "--threads", "1", "--no-ply",
           "--quiet", "--out", run_dir]
    if a.reset:
        cmd += ["--reset-interval", str(a.reset)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr.strip()}")
    seconds = time.time() - t0

    with open(os.path.join(run_dir, "trajectory.txt")) as f:
        est = f.readlines()
    with open(os.path.join(run_dir, "groundtruth.txt")) as f:
        gt = f.readlines()
    pred_depth = sorted(p for p in os.listdir(os.path.join(run_dir, "depth")) if p.endswith(".npy"))
    gt_depth = sorted(os.listdir(os.path.join(a.gt, "depth")))
    out = {"rule": a.rule, "reset": a.reset, "spec": a.spec, "seconds": seconds, "lengths": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for n in lengths:
            if n > len(est):
                continue
            prefix_files(est, n, os.path.join(tmp, "est.txt"))
            prefix_files(gt, n, os.path.join(tmp, "gt.txt"))
            traj = afg_json([a.afg, "eval", "traj", "--gt", os.path.join(tmp, "gt.txt"), "--est",
                             os.path.join(tmp, "est.txt"), "--align", "sim3", "--json"])
            for side, names, src in (("p", pred_depth, os.path.join(run_dir, "depth")), ("g", gt_depth,
                                                                                         os.path.join(a.gt, "depth"))):
                d = os.path.join(tmp, f"{side}{n}")
                os.makedirs(d)
                for name in names[:n]:
                    os.symlink(os.path.join(os.path.abspath(src), name), os.path.join(d, name))
            depth = afg_json([a.afg, "eval", "depth", "--gt", os.path.join(tmp, f"g{n}"), "--pred",
                              os.path.join(tmp, f"p{n}"), "--align", "median", "--json"])
            out["lengths"][str(n)] = {"ate": traj["ate_rmse"], "abs_rel": depth["abs_rel"],
                                      "delta_1_25": depth["delta_1_25"]}

    g = np.genfromtxt(os.path.join(run_dir, "gates.csv"), delimiter=",", names=True)
    m = np.genfromtxt(os.path.join(a.gt, "motion.csv"), delimiter=",", names=True)
    n = min(len(g), len(m))
    alpha, trans, rot = g["alpha"][1:n], m["translation_m"][1:n], m["rotation_deg"][1:n]
    still = trans < 1e-9
    out["alpha"] = {"mean": float(np.mean(alpha)),
                    "static_mean": float(np.mean(alpha[still])) if still.any() else float("nan"),
                    "moving_mean": float(np.mean(alpha[~still])) if (~still).any() else float("nan"),
                    "spearman_translation": spearman(alpha, trans), "spearman_rotation": spearman(alpha, rot)}
    beta = g["beta_mean"][:n]
    out["beta"] = {"mean": float(np.mean(beta)), "std_over_frames": float(np.std(beta)),
                   "cv_over_frames": float(np.std(beta) / np.mean(beta)) if np.mean(beta) > 0 else float("nan"),
                   "within_frame_std": float(np.mean(g["beta_std"][:n]))}
    shutil.rmtree(os.path.join(run_dir, "depth"))
    with open(a.out + ".tmp", "w") as f:
        json.dump(out, f, indent=1)
    os.replace(a.out + ".tmp", a.out)


if __name__ == "__main__":
    main()
