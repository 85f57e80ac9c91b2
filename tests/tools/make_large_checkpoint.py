#!/usr/bin/env python3
"""Writes a synthetic checkpoint with the released CUT3R model's layout and size, for measuring the converter on a
real-sized file (no real checkpoint is needed):

    python3 tests/tools/make_large_checkpoint.py /tmp/cut3r_512_synthetic.pth [--model 512-dpt|224-linear]
    /usr/bin/time -v python3 tools/convert_checkpoint.py /tmp/cut3r_512_synthetic.pth --out /tmp/cut3r-512

The state dict has the exact names, order and shapes of CUT3R-512 (DPT head, 793,307,858 parameters) or CUT3R-224
(linear head), float32, values from a fixed pseudo-random pattern; the DPT duplicates share storage as in the real
state dict; the zip archive is written storage by storage (one tensor in memory at a time), members stored.
Standard library only.
"""

import argparse
import collections
import os
import random
import struct
import sys
import zipfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import cut3r_shapes  # noqa: E402
import torch_writer as tw  # noqa: E402

MODELS = {
    "512-dpt": ((1024, 24, 768, 12, 768, 256, 16, "dpt"),
                "ARCroco3DStereo(ARCroco3DStereoConfig(freeze='encoder', state_size=768, state_pe='2d', "
                "pos_embed='RoPE100', rgb_head=True, pose_head=True, patch_embed_cls='ManyAR_PatchEmbed', "
                "img_size=(512, 512), head_type='dpt', output_mode='pts3d+pose', depth_mode=('exp', -inf, inf), "
                "conf_mode=('exp', 1, inf), pose_mode=('exp', -inf, inf), enc_embed_dim=1024, enc_depth=24, "
                "enc_num_heads=16, dec_embed_dim=768, dec_depth=12, dec_num_heads=12, landscape_only=False))"),
    "224-linear": ((1024, 24, 768, 12, 768, 256, 16, "linear"),
                   "ARCroco3DStereo(ARCroco3DStereoConfig(freeze='encoder', state_size=768, state_pe='2d', "
                   "pos_embed='RoPE100', rgb_head=True, pose_head=True,  img_size=(224, 224), head_type='linear', "
                   "output_mode='pts3d+pose', depth_mode=('exp', -inf, inf), conf_mode=('exp', 1, inf), "
                   "pose_mode=('exp', -inf, inf), enc_embed_dim=1024, enc_depth=24, enc_num_heads=16, "
                   "dec_embed_dim=768, dec_depth=12, dec_num_heads=12))"),
}


class LazyStorage(tw.Storage):
    """A storage whose bytes are produced only when the archive member is written."""

    def __init__(self, key, numel, pattern):
        self.key = key
        self.dtype = "F32"
        self._numel = numel
        self._pattern = pattern

    @property
    def numel(self):
        return self._numel

    def chunks(self):
        left = self._numel * 4
        start = (int(self.key) * 4099 * 4) % len(self._pattern)
        while left:
            piece = self._pattern[start: start + left]
            yield piece
            left -= len(piece)
            start = 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--model", choices=sorted(MODELS), default="512-dpt")
    args = ap.parse_args()
    sizes, text = MODELS[args.model]
    rng = random.Random(7)
    pattern = struct.pack("<262144f", *[rng.gauss(0.0, 0.02) for _ in range(262144)])
    model = collections.OrderedDict()
    storages = {}
    for name, shape in cut3r_shapes.cut3r_shapes(*sizes):
        twin = None
        if ".scratch.layer_rn." in name:  # shares storage with layer{N+1}_rn, written just before it
            i = int(name.rsplit(".", 2)[-2])
            twin = name.replace(f"layer_rn.{i}", f"layer{i + 1}_rn")
        if twin is not None:
            model[name] = model[twin]
            continue
        s = LazyStorage(str(len(storages)), cut3r_shapes.numel(shape), pattern)
        storages[s.key] = s
        model[name] = tw.Tensor(s, 0, shape)
    obj = {"model": model, "args": {"model": text}, "epoch": 0}
    data, used = tw.dumps(obj)
    folder = os.path.splitext(os.path.basename(args.out))[0]
    with zipfile.ZipFile(args.out, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:
        z.writestr(f"{folder}/data.pkl", data)
        for key, s in used.items():
            info = zipfile.ZipInfo(f"{folder}/data/{key}")
            with z.open(info, "w", force_zip64=True) as f:
                for chunk in s.chunks():
                    f.write(chunk)
        z.writestr(f"{folder}/version", "3\n")
    total = sum(s.numel for s in used.values())
    print(f"wrote {args.out}: {len(model)} tensors, {total:,} stored parameters, "
          f"{os.path.getsize(args.out):,} bytes")


if __name__ == "__main__":
    main()
