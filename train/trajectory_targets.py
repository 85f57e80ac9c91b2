#!/usr/bin/python3
"""What a trajectory has to reach on the long-sequence test's sequences: ATE / path of trajectories made from the
rendered cameras themselves, beside the models'.

Every figure is reconstruction_metrics.trajectory_errors (the similarity fit of the reconstruction tests) on the
camera-to-world poses of one sequence. The made trajectories, from the rendered cameras c2w[0..n-1]:

  stopped after k     c2w[min(t, k-1)]            the camera followed for k frames, then held where it was
  at f x the rate     c2w[min(round(f t), n-1)]   the whole path at f times the camera's speed (held at the end)
  held                c2w[0]                      no motion at all

A model that turns by the count of frames at a rate near the camera's, and keeps turning, is an "at f x the rate"
row; one whose stated turn stops growing is a "stopped after k" row. --model rows are `afg run` (ttt3r, the
long-sequence test's rule) on the same sequences; --random adds the random-weight model of the same size (torch).
Writes a markdown table (--out), one column per sequence and their median.

  trajectory_targets.py --render BIN [--afg BIN --model DIR [--label NAME] ...] [--random] [--frames 500] [--sequences 3] --out FILE.md
"""

import argparse
import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import reconstruction_metrics as rm  # noqa: E402
import safetensors_np  # noqa: E402
import sequence_tables  # noqa: E402

STOPS = (0.2, 0.4, 0.6, 0.8)          # "stopped after k": k as these shares of the frames
RATES = (0.25, 0.5, 0.75, 1.25, 1.5, 2.0)


def stopped_after(c2w, k):
    """The cameras c2w [n,4,4] followed for k frames, then held at c2w[k-1]."""
    return c2w[np.minimum(np.arange(len(c2w)), k - 1)]


def at_rate(c2w, f):
    """The path of c2w [n,4,4] travelled at f times its speed: frame t at c2w[round(f t)], held at the last one."""
    return c2w[np.minimum(np.round(f * np.arange(len(c2w))).astype(int), len(c2w) - 1)]


def ate_over_path(est, gt):
    return rm.trajectory_errors(est, gt)[0]


def made_rows(gts):
    """-> [(label, [ATE / path per sequence])] of the made trajectories of the rendered cameras gts."""
    stops = [max(1, round(share * len(gts[0]))) for share in STOPS]
    rows = [(f"stopped after {k} frames", [ate_over_path(stopped_after(g, k), g) for g in gts]) for k in stops]
    rows += [(f"at {f:g}x the rate", [ate_over_path(at_rate(g, f), g) for g in gts]) for f in RATES]
    rows.append(("held at the first camera", [ate_over_path(stopped_after(g, 1), g) for g in gts]))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--render", required=True, help="the afg_render_scenes binary")
    ap.add_argument("--afg", help="the afg binary (for --model and --random)")
    ap.add_argument("--random", action="store_true", help="add the random-weight small model (needs torch)")
    sequence_tables.add_arguments(ap, 500, 3, models_required=False)  # the long-sequence test's 500 frames, 3 sequences
    args = ap.parse_args(argv)
    labels, sequences = sequence_tables.checked(ap, args, 5, "a path to stop along")
    if (args.model or args.random) and not args.afg:
        ap.error("--model and --random run `afg run`: expected --afg BIN")
    with tempfile.TemporaryDirectory() as tmp:
        gts = []
        for _, seed, suffix in sequences:
            spec = f"synthetic:room,frames={args.frames},size={rm.W}x{rm.H}{suffix}"
            gt_file, _ = rm.run_files(tmp, "none", seed, args.frames)
            rm.run([args.render, "--spec", spec, "--seeds", f"{seed}:{seed + 1}", "--out", str(gt_file.parent)])
            gts.append(safetensors_np.read(str(gt_file))["camera_to_world"].astype(np.float64))
        rows = made_rows(gts)
        models = list(zip(labels, args.model))
        if args.random:
            models.append((sequence_tables.RANDOM, rm.random_model_folder(tmp, "small", 0, (rm.H, rm.W))))
        for i, (label, model) in enumerate(models):
            try:
                rows.append((label, sequence_tables.run_ates(args.afg, args.render, model, sequences, args.frames,
                                                             os.path.join(tmp, str(i)))))
            except RuntimeError as e:
                sys.exit(f"trajectory_targets.py: {model}: {e}")
    table = [f"| {label} | " + " | ".join(f"{v:.3f}" for v in vals) + f" | {np.median(vals):.3f} |"
             for label, vals in rows]
    sequence_tables.write(args.out, "train/trajectory_targets.py", argv,
                          f"ATE / path over {args.frames} frames (reconstruction_metrics.trajectory_errors) of "
                          "trajectories made from the rendered cameras, and of the models' `afg run` (ttt3r).",
                          sequences, ("trajectory", "median"), table)


if __name__ == "__main__":
    main()
