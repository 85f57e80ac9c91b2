#!/usr/bin/python3
"""Which path carries what a model knows of earlier frames: ablations of the recurrent step, measured.

For a model folder, on rendered sequences (afg_render_scenes; ground truth depth, poses, intrinsics), each of:
  normal        the ttt3r rule: S_t = S_{t-1} + β_t ⊙ (Ŝ_t − S_{t-1}) (frame 0: full write); pose memory written
  S frozen      S never written after frame 0 (α = 0: the `fixed:0` rule)
  S reset       every frame is decoded against the initial state S_init (nothing carried in S)
  mem frozen    the pose memory is never written (every pose read from its initial value)
  S reset + mem frozen   both: nothing of earlier frames reaches the outputs
runs the PyTorch port (train/cut3r_torch.py; it agrees with `afg trace` within 1e-4) and reports
  ATE          camera centres after align() (train/reconstruction_metrics.py: rotation from the first camera, scale and
               shift fitted), RMSE over the ground-truth path length
  RPE          consecutive relative poses: translation RMSE (after the same scale) over the mean step, rotation (deg)
  abs-rel      self-view depth after one median scale per sequence
  world pts    per-pixel distance of the frame-0-coordinate points (pts3d_in_other_view, the depth's median scale)
               to the ground truth in frame 0's coordinates, median over the sequence's valid pixels / room height
  turn         the largest rotation (deg) of a camera from the first one over the sequence, as the model states it
               and as it is: a model that cannot state a turn it never saw in training stops short of the truth
Writes a markdown table (--out) and a JSON file beside it.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cut3r_torch  # noqa: E402
import families  # noqa: E402
import machine  # noqa: E402
import reconstruction_metrics as rm  # noqa: E402
import safetensors_np  # noqa: E402

ABLATIONS = ("normal", "S frozen", "S reset", "mem frozen", "S reset + mem frozen")


@torch.no_grad()
def rollout(model, sequences, ablations, rule="ttt3r"):
    """Every (sequence, ablation) pair as one batch element of a single recurrent run. sequences: U8 [T, H, W, 3]
    arrays of one shape. -> {(i, ablation): (c2w [T, 4, 4] in frame 0's coordinates, self depth [T, H, W],
    cross points [T, H, W, 3])}."""
    pairs = [(i, ab) for i in range(len(sequences)) for ab in ablations]
    frames = np.stack([sequences[i] for i, _ in pairs])  # [B, T, H, W, 3]
    img = torch.from_numpy((frames.astype(np.float32) / 255.0 - 0.5) / 0.5).permute(0, 1, 4, 2, 3).contiguous()
    B = len(pairs)
    flag = lambda names: torch.tensor([ab in names for _, ab in pairs])[:, None, None]  # noqa: E731
    reset, frozen = flag(("S reset", "S reset + mem frozen")), flag(("S frozen",))
    mem_frozen = flag(("mem frozen", "S reset + mem frozen"))
    S0, mem0 = model.initial_state(B)
    S, mem = S0, mem0
    poses, depth, cross = [], [], []
    for t in range(img.shape[1]):
        s_in = torch.where(reset, S0, S) if t > 0 else S
        m_in = torch.where(mem_frozen, mem0, mem)
        o, S_next, mem = model.step(img[:, t], s_in, m_in, t == 0, rule)
        S = torch.where(frozen, S, S_next) if t > 0 else S_next
        poses.append(cut3r_torch.pose_to_matrix(o["camera_pose"]).double().numpy())
        depth.append(o["pts3d_in_self_view"][..., 2].numpy())
        cross.append(o["pts3d_in_other_view"].numpy())
    poses, depth, cross = np.stack(poses, 1), np.stack(depth, 1), np.stack(cross, 1)
    return {p: (poses[b], depth[b], cross[b]) for b, p in enumerate(pairs)}


def rpe(est, gt, scale):
    """Consecutive relative poses: translation RMSE (est scaled) / mean ground-truth step, mean rotation error (deg)."""
    te, re, steps = [], [], []
    for i in range(len(est) - 1):
        e = np.linalg.inv(est[i]) @ est[i + 1]
        g = np.linalg.inv(gt[i]) @ gt[i + 1]
        te.append(np.sum((scale * e[:3, 3] - g[:3, 3]) ** 2))
        steps.append(np.linalg.norm(g[:3, 3]))
        d = g[:3, :3].T @ e[:3, :3]
        re.append(np.degrees(np.arccos(np.clip((np.trace(d) - 1) / 2, -1, 1))))
    return float(np.sqrt(np.mean(te)) / max(np.mean(steps), 1e-12)), float(np.mean(re))


def metrics(seq, est, depth, cross, room):
    gt_c2w = seq["camera_to_world"].astype(np.float64)
    g = seq["depth"]
    ate, _, (s, _, _) = rm.trajectory_errors(est, gt_c2w)
    rpe_t, rpe_r = rpe(est, gt_c2w, s)
    v = (g > 0) & np.isfinite(depth) & (depth > 0)
    scale = np.median(g[v]) / np.median(depth[v])
    abs_rel = float(np.mean(np.abs(depth[v] * scale - g[v]) / g[v]))
    # ground truth in frame 0's camera coordinates, per pixel
    T, H, W = g.shape
    fx, fy, cx, cy = (float(x) for x in seq["intrinsics"])
    u, w = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([(u - cx) / fx, (w - cy) / fy, np.ones_like(u)], -1)
    rel = np.linalg.inv(gt_c2w[0])[None] @ gt_c2w
    X = np.einsum("tij,thwj->thwi", rel[:, :3, :3], g[..., None] * rays[None]) + rel[:, None, None, :3, 3]
    m = g > 0
    world = float(np.median(np.linalg.norm(scale * cross[m] - X[m], axis=-1))) / room
    return {"ate": ate, "rpe_t": rpe_t, "rpe_r": rpe_r, "abs_rel": abs_rel, "world": world,
            "turn": largest_turn(est), "turn_true": largest_turn(gt_c2w)}


def largest_turn(c2w):
    """The largest rotation angle (deg) of c2w[i] relative to c2w[0]."""
    rel = np.einsum("ji,tjk->tik", c2w[0, :3, :3], c2w[:, :3, :3])
    return float(np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))).max())


def render(renderer, spec, seed, out):
    path = os.path.join(out, f"seed_{seed:06d}.safetensors")
    if not os.path.exists(path):
        subprocess.run([renderer, "--spec", spec, "--seeds", f"{seed}:{seed + 1}", "--out", out], check=True,
                       capture_output=True)
    return safetensors_np.read(path)


def sequences(lengths):
    """(name, renderer keys, seed) of the held-out sequences: the test seed of every training family and the first
    seed of every held-out family."""
    out = [(n, k, families.seeds("test", f)[0]) for f, (n, k) in enumerate(families.TRAIN_FAMILIES)]
    out += [(f"held-out: {n}", k, s[0]) for n, k, s in families.HELD_OUT]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help="model folder (config.json + weights.safetensors)")
    ap.add_argument("--render", required=True, help="the afg_render_scenes binary")
    ap.add_argument("--lengths", default="16,120,500", help="LENGTH[:N],...: sequence lengths (N: only the first N "
                    "sequences at that length)")
    ap.add_argument("--size", default="128x96")
    ap.add_argument("--out", required=True, help="markdown file to write (and .json beside it)")
    ap.add_argument("--random", action="store_true", help="also run a random-weight model of the same size (normal)")
    ap.add_argument("--max-sequences", type=int, default=0, help="use only the first N sequences (0: all)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    model = cut3r_torch.CUT3R.from_folder(args.model).eval()
    rand = None
    if args.random:
        import train
        rand = cut3r_torch.CUT3R(train.model_config("small")).eval()
        train.init_weights(rand, 0)
    # LENGTH or LENGTH:N (the first N sequences at that length)
    lengths = [(int(x.split(":")[0]), int(x.split(":")[1]) if ":" in x else 0) for x in args.lengths.split(",")]
    seqs = sequences(lengths)
    if args.max_sequences:
        seqs = seqs[:args.max_sequences]
    counts = {T: (n or len(seqs)) for T, n in lengths}
    W, H = (int(x) for x in args.size.split("x"))
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for T, _ in lengths:
            rendered = []
            for name, keys, seed in seqs[:counts[T]]:
                spec = f"synthetic:room,frames={T},size={W}x{H}{families.suffix(keys)}"
                rendered.append(render(args.render, spec, seed, os.path.join(tmp, f"T{T}")))
            runs = rollout(model, [r["frames"] for r in rendered], ABLATIONS)
            if rand is not None:
                runs.update({(i, "random weights"): v for (i, _), v in
                             rollout(rand, [r["frames"] for r in rendered], ("normal",)).items()})
            rows = results.setdefault(str(T), {})
            for (i, ab), (est, d, c) in runs.items():
                rows.setdefault(ab, []).append(metrics(rendered[i], est, d, c, families.room_height(seqs[i][1])))
            print(f"T={T}: " + "  ".join(f"{ab} {np.median([r['ate'] for r in rs]):.3f}" for ab, rs in rows.items()),
                  flush=True)
    keys = ("ate", "rpe_t", "rpe_r", "abs_rel", "world")
    lines = [f"<!-- generated by train/diagnose.py --model {args.model} --lengths {args.lengths}"
             f"{' --random' if args.random else ''} on {machine.cpu_model()} -->",
             "",
             "Medians over held-out sequences (" + ", ".join(f"{T} frames: {counts[T]}" for T, _ in lengths) +
             "; in order, the test seed of each training family, then the first seed of each held-out family), "
             "PyTorch port, ttt3r rule unless ablated. ATE over the path length; "
             "RPE translation over the mean step, rotation in degrees; depth abs-rel; world-point error over the "
             "room height. In brackets: the ratio to `normal`. Largest turn: the largest rotation of a camera from the "
             "first one, as stated / as it is (deg).",
             "",
             "| frames | run | ATE | RPE trans | RPE rot (deg) | depth abs-rel | world points | largest turn |",
             "|---:|---|---:|---:|---:|---:|---:|---:|"]
    for T, rows in results.items():
        base = {k: float(np.median([r[k] for r in rows["normal"]])) for k in keys}
        for ab, rs in rows.items():
            med = {k: float(np.median([r[k] for r in rs])) for k in keys}
            cells = [f"{med[k]:.3g}" + ("" if ab == "normal" else f" ({med[k] / max(base[k], 1e-12):.2f}x)")
                     for k in keys]
            turn = f"{np.median([r['turn'] for r in rs]):.0f} / {np.median([r['turn_true'] for r in rs]):.0f}"
            lines.append(f"| {T} | {ab} | " + " | ".join(cells) + f" | {turn} |")
    with open(args.out, "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(os.path.splitext(args.out)[0] + ".json", "w") as f:
        json.dump({"sequences": [list(s) for s in seqs], "counts": counts, "results": results}, f, indent=1)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
