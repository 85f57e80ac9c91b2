#!/usr/bin/python3
"""How far a model states the camera turned, against how far it turned, on the reconstruction tests' sequences.

For each model and each sequence of reconstruction_metrics.SEQUENCES, `afg run` (reconstruction_metrics.evaluate)
gives a trajectory; its largest turn, the largest rotation of a camera from the first one (diagnose.largest_turn),
is set beside the rendered cameras' own. Over the sequences:

  r = corr(stated, true)     (Pearson)

A model that reads its rotation from the images states a larger turn where the camera turns further (r near 1); one
that turns by the count of frames states about the same turn on every sequence (r near 0). Writes a markdown table
(--out), one column per sequence.

  stated_turns.py --afg BIN --render BIN --model DIR [--model DIR ...] [--label NAME ...] [--frames 16] [--sequences 8] --out FILE.md
"""

import argparse
import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import diagnose  # noqa: E402
import reconstruction_metrics as rm  # noqa: E402
import safetensors_np  # noqa: E402
import sequence_tables  # noqa: E402


# Turns (deg) that differ by less than this over the sequences are taken as alike: the table prints them to 0.1°,
# and over 500 frames every camera turns 180° (179.8-179.9), where r would follow rounding noise.
ALIKE_DEG = 1.0


def correlation(stated, true, alike=0.0):
    """Pearson's r of the two lists; None where either spans no more than `alike` (no correlation is defined)."""
    s, t = np.asarray(stated, float), np.asarray(true, float)
    if np.ptp(s) <= alike or np.ptp(t) <= alike:
        return None
    return float(np.corrcoef(s, t)[0, 1])


def turns(afg, render, model, sequences, frames, tmp):
    """-> (stated, true): the largest turn (deg) of each sequence's `afg run` trajectory and of its rendered cameras."""
    model = os.path.normpath(model)
    stated, true = [], []
    for _, seed, suffix in sequences:
        rm.evaluate(afg, render, model, suffix, seed, tmp, frames=frames)
        gt_file, out = rm.run_files(tmp, model, seed, frames)
        est = np.loadtxt(out / "trajectory.txt")
        gt = safetensors_np.read(str(gt_file))
        stated.append(diagnose.largest_turn(rm.tum_to_c2w(est)))
        true.append(diagnose.largest_turn(gt["camera_to_world"].astype(np.float64)))
    return stated, true


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--afg", required=True, help="the afg binary")
    ap.add_argument("--render", required=True, help="the afg_render_scenes binary")
    sequence_tables.add_arguments(ap, rm.T, len(rm.SEQUENCES), models_required=True)
    args = ap.parse_args(argv)
    labels, sequences = sequence_tables.checked(ap, args, 2, "a turn needs two cameras")
    rows, true = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for i, model in enumerate(args.model):  # a folder per model: two model folders may share a name
            os.makedirs(os.path.join(tmp, str(i)))
            try:
                stated, true = turns(args.afg, args.render, model, sequences, args.frames, os.path.join(tmp, str(i)))
            except RuntimeError as e:  # a binary that failed, with its message (a sequence too short for its family)
                sys.exit(f"stated_turns.py: {model}: {e}")
            r = correlation(stated, true, ALIKE_DEG)
            rows.append(f"| {labels[i]} | " + " | ".join(f"{v:.1f}" for v in stated) +
                        f" | {'n/a' if r is None else f'{r:.2f}'} |")
    note = (f" r is n/a where the cameras' turns span no more than {ALIKE_DEG:g}° (here {np.ptp(true):.1f}°)."
            if np.ptp(true) <= ALIKE_DEG else "")
    sequence_tables.write(args.out, "train/stated_turns.py", argv,
                          f"The largest turn (deg) of a camera from the first one over {args.frames} frames, as each "
                          "model states it (`afg run`, the cut3r rule) and as the rendered cameras turn; r: the "
                          "correlation of the two over the sequences." + note, sequences, ("model", "r"),
                          ["| the cameras (truth) | " + " | ".join(f"{v:.1f}" for v in true) + " | 1 |", *rows])


if __name__ == "__main__":
    main()
