#!/usr/bin/python3
"""Writes the Pillow-resized images that tests/eval/image_test.cpp compares afg::eval::resize and preprocess with.

  /usr/bin/python3 tests/data/pillow_resize/make.py      # Debian python3-pil and python3-numpy; rewrites the PNGs here

input.png is a deterministic 101 x 67 RGB pattern (gradients, a checkerboard with sharp edges, seeded noise), so that
every filter tap matters. Each output is Pillow's Image.resize of it (the resampler the C++ code follows):
  lanczos_64x42.png    LANCZOS down (the preprocessing's case: long side 101 > 64)
  lanczos_23x15.png    LANCZOS down by 4.4 (support scaled with the factor)
  bicubic_131x87.png   BICUBIC up (the preprocessing's case when the long side grows)
  bicubic_50x34.png    BICUBIC down
  preprocess_64.png    CUT3R's load_images at size 64 (src/dust3r/utils/image.py), written out here in Python:
                       LANCZOS to long side 64 (64 x 42), centre crop cx = W//2, cy = H//2,
                       halfw = ((2cx)//16)*8, halfh = ((2cy)//16)*8, box (cx-halfw, cy-halfh, cx+halfw, cy+halfh).
"""
import os

import numpy as np
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))


def pattern(w=101, h=67, seed=5):
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    r = 255 * x / (w - 1)
    g = 255 * y / (h - 1)
    b = np.where(((x // 7) + (y // 5)) % 2 == 0, 230.0, 20.0)
    noise = np.random.default_rng(seed).integers(-40, 41, size=(h, w, 3))
    img = np.stack([r, g, b], axis=-1) + noise
    return Image.fromarray(np.clip(np.rint(img), 0, 255).astype(np.uint8), "RGB")


def main():
    src = pattern()
    src.save(os.path.join(HERE, "input.png"))
    cases = [("lanczos", 64, 42, Image.LANCZOS), ("lanczos", 23, 15, Image.LANCZOS),
             ("bicubic", 131, 87, Image.BICUBIC), ("bicubic", 50, 34, Image.BICUBIC)]
    for name, w, h, f in cases:
        src.resize((w, h), f).save(os.path.join(HERE, f"{name}_{w}x{h}.png"))
    # CUT3R's crop at size 64
    W1, H1 = src.size
    S = max(W1, H1)
    resized = src.resize((round(W1 * 64 / S), round(H1 * 64 / S)), Image.LANCZOS)
    W, H = resized.size
    cx, cy = W // 2, H // 2
    halfw, halfh = ((2 * cx) // 16) * 8, ((2 * cy) // 16) * 8
    resized.crop((cx - halfw, cy - halfh, cx + halfw, cy + halfh)).save(os.path.join(HERE, "preprocess_64.png"))


if __name__ == "__main__":
    main()
