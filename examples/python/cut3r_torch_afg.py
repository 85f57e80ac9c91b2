#!/usr/bin/env python3
"""The project's PyTorch CUT3R (train/cut3r_torch.py) with its state update gated by afg, on an image folder.

CUT3R overwrites its state with the decoder's candidate, S ← Ŝ. Here the port computes Ŝ as usual and afg writes it:

    S ← S + α·β ⊙ (Ŝ − S)      α from the frame's novelty (g: mean encoder token, p: refined pose token),
                               β from the state decoder's cross-attention logits (docs/gate-rules.md)

in place on the port's own torch tensor. The same frames go through the C++ reference model (afg.Session) with the
same rule, and both are printed side by side: α per frame and the camera centre, which agree to float rounding.

    python3 cut3r_torch_afg.py FOLDER [--model models/cut3r-small] [--rule afg-pose]

Frames must have the model's input size (the shipped model: 128x96); the lines marked `# afg` are the whole change to
the ungated loop.
"""
import argparse
import os
import sys

import numpy as np
import torch

import afg

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
import cut3r_torch  # noqa: E402


def normalise(image):
    """H x W x 3 uint8 -> [1, 3, H, W] float32 in [-1, 1] (CUT3R's ImgNorm)."""
    return torch.from_numpy((image.astype(np.float32) / 255.0 - 0.5) / 0.5).permute(2, 0, 1)[None].contiguous()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--model", default=os.path.join(ROOT, "models", "cut3r-small"))
    ap.add_argument("--rule", default="afg-pose")
    args = ap.parse_args()
    torch.set_num_threads(1)
    model = cut3r_torch.CUT3R.from_folder(args.model).eval()
    c = model.c
    rule = afg.Rule(args.rule)                                                      # afg
    gate = rule.make_state(afg.GateShape(tokens=c.N, channels=c.D, image_feature_dim=c.E, pose_feature_dim=c.D,  # afg
                                         layers=c.dec_depth, heads=c.state_heads, head_dim=c.D // c.state_heads))
    reference = afg.Session(afg.Model.load(args.model), args.rule)
    with torch.no_grad():
        S, mem = model.initial_state(1)
        S = S.contiguous().clone()  # the state tensor afg writes in place
        worst_alpha, worst_centre = 0.0, 0.0
        for t, path in enumerate(afg.list_images(args.folder)):
            image = afg.load_image(path)
            out, _, mem = model.step(normalise(image), S, mem, t == 0, "cut3r")  # the port's own write is not used
            rule.begin_frame(gate)                                                                 # afg
            for layer, logits in enumerate(out["logits"]):                                         # afg
                for head in range(logits.shape[1]):                                                # afg
                    rule.observe_logits(gate, layer, head, logits[0, head].contiguous())           # afg
            report = rule.update(gate, S[0], out["state_new"][0].contiguous(),                     # afg
                                 image_feature=out["g"][0].contiguous(), pose_feature=out["pose_out"][0].contiguous())
            ref = reference.step(image)
            centre = out["camera_pose"][0, :3].numpy()
            worst_alpha = max(worst_alpha, abs(report.alpha - ref["alpha"]))
            worst_centre = max(worst_centre, float(np.abs(centre - ref["camera_pose"][:3]).max()))
            print(f"frame {t:3d}  alpha torch {report.alpha:.6f}  C++ {ref['alpha']:.6f}  "
                  f"camera {np.array2string(centre, precision=4)}{'  (bypass)' if report.bypass else ''}")
    print(f"max |alpha torch - C++| {worst_alpha:.3g}, max |camera centre torch - C++| {worst_centre:.3g}")


if __name__ == "__main__":
    main()
