#!/usr/bin/env python3
"""The reference CUT3R port on an image folder, with numpy: per frame the camera pose, the median depth and the gate.

    python3 reference_folder.py FOLDER [--model MODEL_DIR | --random tiny] [--rule afg-pose] [--size 512]

Images are read in natural order and preprocessed as `afg run` does; outputs are numpy arrays (Session.step)."""
import argparse

import numpy as np

import afg


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--model", help="model folder (config.json + weights.safetensors)")
    ap.add_argument("--random", default="tiny", help="random-weight preset when --model is not given")
    ap.add_argument("--rule", default="afg-pose")
    ap.add_argument("--size", type=int, default=0, help="model input long side (0: the model folder's own, else 512)")
    args = ap.parse_args()
    model = afg.Model.load(args.model) if args.model else afg.Model.random(args.random, 0)
    session = afg.Session(model, args.rule, size=args.size)
    centres = []
    for path in afg.list_images(args.folder):
        out = session.step(afg.load_image(path))
        centres.append(out["camera_to_world"][:3, 3])
        confident = out["confidence"] > np.median(out["confidence"])
        print(f"frame {out['frame']:3d}  depth median {np.median(out['depth'][confident]):8.4f}  "
              f"camera {np.array2string(centres[-1], precision=3)}  alpha {out['alpha']:.3f}")
    if centres:
        print(f"{len(centres)} frames, path length {np.sum(np.linalg.norm(np.diff(centres, axis=0), axis=1)):.4f}")


if __name__ == "__main__":
    main()
