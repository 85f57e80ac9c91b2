#!/usr/bin/python3
"""One held-out test sequence's ground truth, from the project's renderer: afg_render_scenes writes
seed_NNNNNN.safetensors (frames, depth, camera_to_world, intrinsics); this splits its depth into one float32 .npy per
frame (the layout `afg eval depth --gt` reads) and writes the per-frame camera motion (for α against motion).

  ground_truth.py --render BIN --spec SPEC --seed S --out DIR
  -> DIR/camera_to_world.npy [T, 4, 4], DIR/depth/NNNNNN.npy, DIR/motion.csv (frame, translation [m], rotation [deg] since the
     previous frame; frame 0: 0, 0)
"""

import argparse
import glob
import os
import shutil
import subprocess
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "train"))
import safetensors_np  # noqa: E402


def motion(c2w):
    """[T, 4, 4] camera-to-world -> [T, 2]: translation (m) and rotation (degrees) since the previous frame."""
    out = np.zeros((len(c2w), 2))
    for t in range(1, len(c2w)):
        out[t, 0] = np.linalg.norm(c2w[t, :3, 3] - c2w[t - 1, :3, 3])
        R = c2w[t - 1, :3, :3].T @ c2w[t, :3, :3]
        out[t, 1] = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--render", required=True)
    ap.add_argument("--spec", required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    tmp = os.path.join(a.out, "render.tmp")
    subprocess.run([a.render, "--spec", a.spec, "--seeds", f"{a.seed}:{a.seed + 1}", "--out", tmp], check=True,
                   stdout=subprocess.DEVNULL)
    (path,) = glob.glob(os.path.join(tmp, "seed_*.safetensors"))
    gt = safetensors_np.read(path)
    depth_dir = os.path.join(a.out, "depth")
    os.makedirs(depth_dir, exist_ok=True)
    for t, d in enumerate(gt["depth"]):
        np.save(os.path.join(depth_dir, f"{t:06d}.npy"), d.astype(np.float32))
    m = motion(gt["camera_to_world"].astype(np.float64))
    with open(os.path.join(a.out, "motion.csv"), "w") as f:
        f.write("frame,translation_m,rotation_deg\n")
        for t, (tr, rot) in enumerate(m):
            f.write(f"{t},{tr:.9g},{rot:.9g}\n")
    np.save(os.path.join(a.out, "camera_to_world.npy"), gt["camera_to_world"])
    shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
