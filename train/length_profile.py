#!/usr/bin/python3
"""Where a model loses the trajectory: the long-sequence test's measure at several sequence lengths.

For each length F and each model, the median over the sequences (the first --sequences of
reconstruction_metrics.SEQUENCES) of ATE / path of `afg run` (ttt3r, reconstruction_metrics.evaluate), and its ratio
to the random-weight model's on the same sequences and length:

  ratio(F) = median_s ATE/path(model, s, F) / median_s ATE/path(random, s, F)

tests/train/test_state_dependence.py asks ratio(120) <= 0.3 and ratio(500) <= 0.7 on the first 5 and 3 sequences.
A model that follows the camera only as far as its training windows reach keeps a low ratio up to about their span
and rises toward 1 past it. Writes a markdown table (--out): a row per model, a column per length, each cell the
ratio and, in brackets, the median itself. Needs torch (the random-weight model).

  length_profile.py --afg BIN --render BIN --model DIR [--label NAME] ... [--lengths 60,120,250,378,500] [--sequences 3] --out FILE.md
"""

import argparse
import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import reconstruction_metrics as rm  # noqa: E402
import sequence_tables  # noqa: E402

def lengths_arg(text):
    """'60,120' -> [60, 120]: distinct lengths of at least 2 frames, in rising order."""
    try:
        lengths = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected frame counts separated by commas, e.g. 60,120,500")
    if min(lengths) < 2 or lengths != sorted(set(lengths)):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct counts of at least 2 frames, in rising order")
    return lengths


def medians(afg, render, model, sequences, lengths, folder):
    """-> [median over sequences of ATE / path (sequence_tables.run_ates)] per length, the runs in folder."""
    return [float(np.median(sequence_tables.run_ates(afg, render, model, sequences, frames, folder)))
            for frames in lengths]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--afg", required=True, help="the afg binary")
    ap.add_argument("--render", required=True, help="the afg_render_scenes binary")
    ap.add_argument("--lengths", type=lengths_arg, default=[60, 120, 250, 378, 500],
                    help="sequence lengths in frames, comma-separated (default 60,120,250,378,500)")
    sequence_tables.add_arguments(ap, None, 3, models_required=True)  # the 500-frame test's 3 sequences
    args = ap.parse_args(argv)
    labels, sequences = sequence_tables.checked(ap, args)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            random = medians(args.afg, args.render, rm.random_model_folder(tmp, "small", 0, (rm.H, rm.W)), sequences,
                             args.lengths, os.path.join(tmp, "r"))
            rows = [(label, medians(args.afg, args.render, model, sequences, args.lengths, os.path.join(tmp, str(i))))
                    for i, (label, model) in enumerate(zip(labels, args.model))]
        except RuntimeError as e:
            sys.exit(f"length_profile.py: {e}")
    table = [f"| {sequence_tables.RANDOM} | " + " | ".join(f"1x ({r:.3f})" for r in random) + " |"]
    table += [f"| {label} | " + " | ".join(f"{m / r:.3f}x ({m:.3f})" for m, r in zip(vals, random)) + " |"
              for label, vals in rows]
    names = ", ".join(f"{name} {seed}" for name, seed, _ in sequences)
    sequence_tables.write_table(args.out, "train/length_profile.py", argv,
                                f"ATE / path (reconstruction_metrics.evaluate, ttt3r) over the random-weight model's, "
                                f"the median over {len(sequences)} sequences ({names}); in brackets the median itself.",
                                ["model", *(f"{f} frames" for f in args.lengths)], table)


if __name__ == "__main__":
    main()
