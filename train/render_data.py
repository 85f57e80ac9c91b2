#!/usr/bin/python3
"""Renders the training or validation data of the shipped model: every training family of train/families.py, its
seeds of the split, through the project's renderer (afg_render_scenes), into one folder of seed_*.safetensors.

    /usr/bin/python3 train/render_data.py --render build/reference/eval/afg_render_scenes --split train --out data/train
    /usr/bin/python3 train/render_data.py --render build/reference/eval/afg_render_scenes --split val   --out data/val
    (the shipped model: --frames 128 --fps 15 for both splits)
"""
import argparse
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import families  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--render", required=True, help="the afg_render_scenes binary")
    ap.add_argument("--split", required=True, choices=("train", "val", "test"))
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--size", default="128x96")
    ap.add_argument("--fps", type=float, default=30.0, help="the renderer's frame rate: lower moves the camera "
                    "further per frame (the orbit returns every 2π/0.22 s ≈ 28.6 s)")
    a = ap.parse_args()
    for f, (name, keys) in enumerate(families.TRAIN_FAMILIES):
        lo, hi = families.seeds(a.split, f)
        spec = f"synthetic:room,frames={a.frames},size={a.size},fps={a.fps:g}{families.suffix(keys)}"
        print(f"{name}: seeds {lo}:{hi}  {spec}", flush=True)
        subprocess.run([a.render, "--spec", spec, "--seeds", f"{lo}:{hi}", "--out", a.out], check=True)


if __name__ == "__main__":
    main()
