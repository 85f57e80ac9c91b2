"""Reconstruction metrics of a model folder on synthetic sequences, computed from the renderer's own ground truth
(afg_render_scenes: depth, camera-to-world poses, intrinsics) and `afg run`'s files, independently of the afg
evaluation code. Used by tests/train/test_trained_model.py (bounds) and train/model_card.py (the shipped model's
README).

  trajectory  trajectory.txt (TUM: t tx ty tz qx qy qz qw, camera-to-world) brought into the renderer's world by a
              similarity (rotation from the first camera, scale and shift fitted to the camera centres; align()):
              ATE RMSE over the path length, and the largest rotation error of an aligned camera; the rotation of
              the first camera itself (the model's world is its first camera: ~0)
  depth       depth/*.npy against the rendered depth: abs-rel after one median scale per sequence, δ < 1.25
  points      points.ply (binary: 3 float32 + 3 uint8) in the estimated first camera's frame, scaled by the depth's
              median scale, placed at the rendered first camera: accuracy (median distance of a point to the
              ground-truth surface points) and completeness (the other way), over the room's height (3 m by default)
"""

import os
import subprocess
import sys

from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import families  # noqa: E402
import safetensors_np  # noqa: E402

# The sequences: the test seeds of every training family (train/families.py; train.py's data holds other seeds of
# the same families) and three seeds of a layout family never seen in training; 16 frames at the shipped model's input
# size (no resize or crop). (family, seed, renderer keys as a spec suffix)
W, H, T = 128, 96, 16
SEQUENCES = [(name, s, families.suffix(keys)) for f, (name, keys) in enumerate(families.TRAIN_FAMILIES)
             for s in range(*families.seeds("test", f))] + \
            [(f"held-out: {families.HELD_OUT[0][0]}", s, families.suffix(families.HELD_OUT[0][1]))
             for s in families.HELD_OUT[0][2]]


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr.strip()}")
    return r


def quat_to_matrix(q):
    """[qx, qy, qz, qw] (TUM order) -> 3x3 rotation."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def align(est_c2w, gt_c2w):
    """The similarity (s, R, t) taking estimated world coordinates to the renderer's: R from the first camera
    (R_gt,0 R_est,0ᵀ: the model's world is its first camera), s and t minimising Σ ‖c_gt − (s R c_est + t)‖² over the
    camera centres. (A Umeyama fit on the centres alone is degenerate here: 16 frames of a hand-held path are
    nearly collinear, which leaves the rotation about the path free.)"""
    R = gt_c2w[0, :3, :3] @ est_c2w[0, :3, :3].T
    a = (R @ est_c2w[:, :3, 3].T).T
    b = gt_c2w[:, :3, 3]
    a0, b0 = a - a.mean(0), b - b.mean(0)
    s = (a0 * b0).sum() / max((a0 * a0).sum(), 1e-12)
    return s, R, b.mean(0) - s * a.mean(0)


def tum_to_c2w(rows):
    """TUM rows [t, tx, ty, tz, qx, qy, qz, qw] -> [n, 4, 4] camera-to-world."""
    out = np.tile(np.eye(4), (len(rows), 1, 1))
    for i, r in enumerate(rows):
        out[i, :3, :3] = quat_to_matrix(r[4:8])
        out[i, :3, 3] = r[1:4]
    return out


def first_rotation_deg(est_c2w):
    """The rotation angle (degrees) of the first estimated camera-to-world: CUT3R's world is its first camera, so a
    model states ~0 there; a convention bug in the file (quaternion order, a world-to-camera pose) does not."""
    R = est_c2w[0, :3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def trajectory_errors(est_c2w, gt_c2w):
    """ATE RMSE over the ground-truth path length and the largest rotation error (degrees) after align()."""
    s, R, t = align(est_c2w, gt_c2w)
    centres = (s * (R @ est_c2w[:, :3, 3].T)).T + t
    ate = np.sqrt(((centres - gt_c2w[:, :3, 3]) ** 2).sum(1).mean())
    path = np.linalg.norm(np.diff(gt_c2w[:, :3, 3], axis=0), axis=1).sum()
    rot = [np.degrees(np.arccos(np.clip((np.trace(g[:3, :3].T @ R @ e[:3, :3]) - 1) / 2, -1, 1)))
           for e, g in zip(est_c2w, gt_c2w)]
    return ate / path, max(rot), (s, R, t)


def read_ply(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    n = int(next(line.split()[2] for line in header.splitlines() if line.startswith("element vertex")))
    assert "format binary_little_endian" in header
    fields = [("xyz", "<f4", 3), ("rgb", "u1", 3)] + ([("confidence", "<f4")] if "property float confidence" in header else [])
    rec = np.frombuffer(data[end:], dtype=np.dtype(fields), count=n)
    return rec["xyz"].astype(np.float64)


def nearest_distances(a, b, chunk=512):
    """For every row of a, the distance to its nearest row of b (brute force)."""
    out = np.empty(len(a))
    for i in range(0, len(a), chunk):
        d = ((a[i:i + chunk, None, :] - b[None, :, :]) ** 2).sum(-1)
        out[i:i + chunk] = np.sqrt(d.min(1))
    return out


def run_files(tmp, model, seed, frames=None, rule="cut3r", device="cpu"):
    """-> (ground-truth file, run folder) that evaluate() writes in tmp: tmp/gt_<seed>[_<frames>]/seed_<seed>.safetensors
    and tmp/<model folder name>[_<device>]_<seed>[_<frames>][_<rule>]."""
    tmp = Path(tmp)
    tag = "" if frames is None or frames == T else f"_{frames}"
    safe_rule = "".join(ch if ch.isalnum() else "-" for ch in rule)
    dev = "" if device == "cpu" else f"_{device}"
    return (tmp / f"gt_{seed}{tag}" / f"seed_{seed:06d}.safetensors",
            tmp / f"{os.path.basename(model)}{dev}_{seed}{tag}{'' if rule == 'cut3r' else '_' + safe_rule}")


def evaluate(afg, render, model, family_suffix, seed, tmp, rule="cut3r", frames=None, device="cpu"):
    """Runs `afg run --model model --rule rule --device device` on one sequence of `frames` frames (ground truth
    rendered into tmp once) -> the metrics. The files it leaves: run_files()."""
    n = T if frames is None else frames
    spec = f"synthetic:room,frames={n},size={W}x{H}{family_suffix}"
    gt_file, out = run_files(tmp, model, seed, n, rule, device)
    if not gt_file.exists():
        run([render, "--spec", spec, "--seeds", f"{seed}:{seed + 1}", "--out", str(gt_file.parent)])
    gt = safetensors_np.read(str(gt_file))
    run([afg, "run", "--model", model, "--input", f"{spec},seed={seed}", "--rule", rule, "--threads", "1",
         "--device", device, "--quiet", "--out", str(out)])

    # trajectory
    est = np.loadtxt(out / "trajectory.txt")
    assert est.shape == (n, 8)
    c2w = gt["camera_to_world"].astype(np.float64)
    ate_over_path, rotation_deg, _ = trajectory_errors(tum_to_c2w(est), c2w)

    # depth: one median scale over the sequence, on pixels with ground truth
    pred = np.stack([np.load(out / "depth" / f"{i:06d}.npy") for i in range(n)])
    g = gt["depth"]
    assert pred.shape == g.shape
    v = (g > 0) & np.isfinite(pred) & (pred > 0)
    depth_scale = np.median(g[v]) / np.median(pred[v])
    p = pred[v] * depth_scale
    abs_rel = float(np.mean(np.abs(p - g[v]) / g[v]))
    delta = float(np.mean(np.maximum(p / g[v], g[v] / p) < 1.25))

    # points: the ply in the estimated first camera's frame, scaled as the depth maps are, placed at the rendered
    # first camera; against the rendered surfaces of every frame. (A cloud is stitched by the poses, so translations
    # out of scale with the depth spread it: that shows here.)
    first = tum_to_c2w(est[:1])[0]
    pts = read_ply(out / "points.ply")
    pts = (c2w[0, :3, :3] @ (depth_scale * (first[:3, :3].T @ (pts - first[:3, 3]).T))).T + c2w[0, :3, 3]
    fx, fy, cx, cy = (float(x) for x in gt["intrinsics"])
    u, w = np.meshgrid(np.arange(0, W, 2) + 0.5, np.arange(0, H, 2) + 0.5)
    surface = []
    for i in range(n):
        d = g[i, ::2, ::2]
        m = d > 0
        X = np.stack([(u[m] - cx) / fx * d[m], (w[m] - cy) / fy * d[m], d[m]], 1)
        surface.append((c2w[i, :3, :3] @ X.T).T + c2w[i, :3, 3])
    surface = np.concatenate(surface)
    rng = np.random.default_rng(seed)
    a = pts[rng.choice(len(pts), min(len(pts), 3000), replace=False)]
    b = surface[rng.choice(len(surface), min(len(surface), 3000), replace=False)]
    room = families.room_height(family_suffix.lstrip(","))
    # long runs: a fixed-size sample of the surface (the brute-force search is O(|a| |surface|))
    ref = surface[::3] if len(surface) <= 60000 else surface[rng.choice(len(surface), 20000, replace=False)]
    accuracy = float(np.median(nearest_distances(a, ref))) / room
    cloud = pts[::2] if len(pts) <= 120000 else pts[rng.choice(len(pts), 40000, replace=False)]
    completeness = float(np.median(nearest_distances(b, cloud))) / room
    return {"ate_over_path": ate_over_path, "rotation_deg": rotation_deg,
            "first_rotation_deg": first_rotation_deg(tum_to_c2w(est)), "abs_rel": abs_rel, "delta_1_25": delta,
            "accuracy": accuracy, "completeness": completeness, "points": len(pts)}


def random_model_folder(out_dir, preset, seed, img_hw):
    """train.py's initialisation of a preset (no training step), exported as train.py exports it: the random-weight
    model of the same size a trained one is compared with. Needs torch. Returns the model folder."""
    import cut3r_torch
    import train
    model = cut3r_torch.CUT3R(train.model_config(preset))
    train.init_weights(model, seed)
    ckpt = os.path.join(out_dir, "random.pth")
    model.save_checkpoint(ckpt, img_hw)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    run([sys.executable, os.path.join(root, "tools", "convert_checkpoint.py"), ckpt, "--out",
         os.path.join(out_dir, "random"), "--quiet"])
    return os.path.join(out_dir, "random")

