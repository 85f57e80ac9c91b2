#!/usr/bin/python3
"""Trains a small CUT3R (train/cut3r_torch.py) on the project's synthetic sequences (tools/render_scenes.cpp).

Objective, after CUT3R's training criterion `ConfLoss(Regr3DPoseBatchList(L21, norm_mode='?avg_dis'), alpha=0.2) +
RGBLoss(MSE)` (CUT3R/CUT3R src/dust3r/losses.py; paper: CUT3R, "Continuous 3D Perception Model with Persistent State"):
  ground truth  X_i = depth_i · K⁻¹ [u + ½, v + ½, 1] (pixel centres, own camera), valid where depth > 0;
                self view  P_i = X_i;  cross view  Q_i = T_0⁻¹ T_i X_i  (T_i = camera-to-world: points in camera 0's frame);
                pose  (t_i, q_i) = absT_quaR(T_0⁻¹ T_i)  (q = [w, x, y, z], w >= 0 as the model outputs it)
  scale         'avg_dis' over the group: s = Σ ‖p‖ / #valid over the self and cross points of all views of a sequence,
                separately for the ground truth (s_gt) and the prediction (s_pr, on the ground truth's valid pixels);
                points and pose translations are divided by their own s ('?': the synthetic data is treated as
                non-metric, as CUT3R does for datasets without metric scale). s is clipped below at 1e-3.
                (DUSt3R's avg_dis; CUT3R's normalize_pointcloud_group also receives the detached log-confidences, and
                whether it weights by them was not checked here: this normalisation is unweighted.)
  regression    ℓ = ‖P̂/s_pr − P/s_gt‖₂ per valid pixel (L21), likewise for the cross view with Q
  confidence    per view and per branch: mean over the batch's valid pixels of ℓ·c − α·log c (c = conf_self resp. conf,
                α = 0.2);
                L_pts = 2 · mean over the 2T view-branches
  pose          L_pose = mean_i ‖t̂_i/s_pr − t_i/s_gt‖ + mean_i ‖q̂_i − q_i‖
  rgb           L_rgb = mean (rgb − img)² (img normalised to [−1, 1])
  total         L = L_pts + L_pose + L_rgb
Sequences: windows of --frames consecutive frames (random start, stride 1 or 2) run recurrently from the initial
state with CUT3R's update rule (S_t = Ŝ_t, every frame a full write) and back-propagated through the whole window, so
the state and the pose memory are trained. With --chunks K, a window of K chunks is trained chunk by chunk
(truncated back-propagation through time): one optimiser update per chunk, the state carried detached from one
chunk to the next, so windows reach far into a sequence at the memory of one chunk. Optimiser AdamW (β = (0.9, 0.95),
weight decay 0.05 as CUT3R), linear warm-up then cosine decay, gradient norm clipped at 1 (ours).

Seeded: the batch of step k depends only on (--seed, k), so a resumed run draws the same batches. Resumable: OUT/last.pth
(model, optimiser, step, history) is written every --save-every steps and read back on start. Progress: one line
every --log-every steps (loss terms, steps/s, CPU seconds per step). Curves: OUT/loss.svg. At the end: OUT/model.pth in the released
checkpoint layout and OUT/model/ (config.json + weights.safetensors) through tools/convert_checkpoint.py.
"""

import argparse
import glob
import json
import math
import os
import subprocess
import sys
import time

# numpy's BLAS (OpenBLAS) would start a thread per core for the few small matrix products of the data pipeline and
# keep them spinning beside torch's: measured on 2 cores, small preset, 1 torch thread: 0.43 steps/s with it, 0.54
# without. Set before numpy loads; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cut3r_torch  # noqa: E402
import safetensors_np  # noqa: E402

# Model sizes ("model" sections of config.json); patch 16, linear head.
PRESETS = {
    "tiny": dict(enc=(32, 2, 2), dec=(32, 2, 2), state=16, mem=8),    # smoke tests
    "small": dict(enc=(96, 4, 4), dec=(64, 4, 4), state=64, mem=16),  # the shipped size (sized for 2 h on 2 cores)
}


def model_config(preset, patch=16):
    p = PRESETS[preset]
    (E, Le, He), (D, Ld, Hd) = p["enc"], p["dec"]
    return {
        "enc_embed_dim": E, "enc_depth": Le, "enc_num_heads": He, "dec_embed_dim": D, "dec_depth": Ld,
        "dec_num_heads": Hd, "state_dec_num_heads": Hd, "state_size": p["state"], "state_pe": "2d",
        "local_mem_size": p["mem"], "ray_enc_depth": 2, "patch_size": patch, "rope": {"base": 100.0},
        "encoder_qk_fp16_around_rope": True, "mlp_ratio": 4, "layernorm_eps": 1e-6,
        "pose_retriever": {"dim": 2 * D, "num_heads": Hd, "write_blocks": 2, "read_blocks": 2, "mlp_ratio": 4},
        "head_type": "linear", "conf_mode": ["exp", 1, "inf"], "rgb_head": True,
        "final_transform": {"blocks": 2, "num_heads": Hd, "mlp_ratio": 4}, "pose_head_mlp": {"hidden": 4 * D},
        "linear_head": {"mlp_hidden": 4 * D},
    }


def widen_state(tokens, n):
    """The initial state tokens [w*w, D] (CUT3R's 2d state grid, w even) -> [n, D] on the (k w) x (k w) grid of
    n = (k w)^2 tokens: token (i, j) of the larger grid is token (i // k, j // k) of the smaller one."""
    w = math.isqrt(tokens.shape[0])
    big = math.isqrt(n)
    if w * w != tokens.shape[0] or w % 2 or big * big != n or big % w:
        raise ValueError(f"expected a square grid of an even width w for the init's {tokens.shape[0]} tokens and "
                         f"n = (k w)^2 for an integer k, got n = {n}")
    k = big // w
    grid = tokens.reshape(w, w, -1)
    return np.ascontiguousarray(grid.repeat(k, 0).repeat(k, 1).reshape(n, -1))


def init_weights(model, seed):
    """CroCo's init: Linear and patch-embedding Conv xavier-uniform (on the weight viewed [out, -1]) with zero bias,
    LayerNorm (1, 0); tokens and memory N(0, 0.02). Every parameter is set here, from `seed` alone."""
    torch.manual_seed(seed)
    for m in model.modules():
        if isinstance(m, (torch.nn.Linear, torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
            torch.nn.init.xavier_uniform_(m.weight.data.view(m.weight.shape[0], -1))
            if m.bias is not None:
                torch.nn.init.zeros_(m.bias)
        elif isinstance(m, torch.nn.LayerNorm):
            torch.nn.init.ones_(m.weight)
            torch.nn.init.zeros_(m.bias)
    for p in (model.pose_token, model.masked_img_token, model.masked_ray_map_token, model.pose_retriever.masked_token,
              model.pose_retriever.mem, model.register_tokens.weight):
        torch.nn.init.normal_(p, std=0.02)


# ---- data ----------------------------------------------------------------------------------------------------------

class Sequences:
    """The seed_*.safetensors files of a folder (frames U8 [T,H,W,3], depth F32 [T,H,W], camera_to_world F32 [T,4,4],
    intrinsics F32 [4]), held in memory."""

    def __init__(self, folder):
        files = sorted(glob.glob(os.path.join(folder, "seed_*.safetensors")))
        if not files:
            raise SystemExit(f"train.py: no seed_*.safetensors in {folder} (write them with afg_render_scenes)")
        self.seqs = [safetensors_np.read(f) for f in files]
        shapes = {s["frames"].shape[1:] for s in self.seqs}
        if len(shapes) != 1:
            raise SystemExit(f"train.py: {folder}: sequences of different image sizes {sorted(shapes)}")
        self.T = min(s["frames"].shape[0] for s in self.seqs)
        self.H, self.W = self.seqs[0]["frames"].shape[1:3]

    def window(self, i, start, frames, stride, offsets=None):
        """Frames start + stride * k of sequence i, k < frames; or start + offsets[k] where offsets is given."""
        s = self.seqs[i]
        idx = start + (stride * np.arange(frames) if offsets is None else offsets)
        return s["frames"][idx], s["depth"][idx], s["camera_to_world"][idx], s["intrinsics"]

    def batch(self, rng, batch, frames, max_stride=2):
        return collate(self.windows(rng, batch, frames, max_stride))

    def windows(self, rng, batch, frames, max_stride=2, min_stride=1, per_frame=False):
        """batch windows of frames frames at a stride drawn in [min_stride, max_stride] (capped where the sequences
        are too short); per_frame: each frame's step from the one before drawn on its own in that range."""
        out = []
        for _ in range(batch):
            fits = max(1, min(max_stride, (self.T - 1) // max(1, frames - 1)))
            low = min(min_stride, fits)
            offsets = None
            if per_frame:
                offsets = np.concatenate([[0], np.cumsum(rng.integers(low, fits + 1, size=frames - 1))])
                stride, span = 0, int(offsets[-1]) + 1
            else:
                stride = int(rng.integers(low, fits + 1)) if self.T >= 2 * frames or max_stride > 2 else low
                span = stride * (frames - 1) + 1
            if span > self.T:
                raise SystemExit(f"train.py: --frames {frames} needs sequences of >= {span} frames, have {self.T}")
            out.append(self.window(int(rng.integers(len(self.seqs))), int(rng.integers(self.T - span + 1)), frames,
                                   stride, offsets))
        return out


def some_played_backwards(windows, share, seed, step):
    """--reverse-share: each window's frames in reverse order (its camera travels its path the other way) with
    probability share, drawn from (seed, step) on a stream of their own, so that the windows' own draws do not
    depend on the share."""
    if not share:
        return windows
    backwards = np.random.default_rng([seed, step, 2]).random(len(windows)) < share
    return [reordered(w, np.arange(len(w[0]))[::-1]) if b else w for w, b in zip(windows, backwards)]


def reordered(window, order):
    """A window (frames, depth, camera_to_world, intrinsics) with its frames taken in `order` (copies)."""
    f, d, c, k = window
    return f[order], d[order], c[order], k


def revisit_order(frames, turn):
    """The frame order of a window that turns back: frames 0..turn, then turn-1, turn-2, ... down the way it came,
    frames entries in all (turn >= (frames - 1) / 2, so it never goes before frame 0)."""
    i = np.arange(frames)
    return np.where(i <= turn, i, 2 * turn - i)


def some_revisiting(windows, share, seed, step):
    """--revisit-share: with probability share (drawn from (seed, step) on a stream of their own, as
    --reverse-share), a window of F frames goes forward to a frame drawn in [ceil((F-1)/2), F-2] and comes back
    the way it came (revisit_order): the camera returns to places S has seen, at poses it has stated before."""
    if not share:
        return windows
    r = np.random.default_rng([seed, step, 3])
    out = []
    for w in windows:
        F = len(w[0])
        if r.random() < share and F >= 3:
            w = reordered(w, revisit_order(F, int(r.integers(F // 2, F - 1))))  # F // 2 = ceil((F - 1) / 2)
        out.append(w)
    return out


def collate(windows, with_rays=False):
    """-> img [B,T,3,H,W] in [-1,1], pts_self / pts_cross [B,T,H,W,3], valid [B,T,H,W], pose_gt [B,T,7]
    (+ with_rays: the ray maps of every frame's camera in frame 0's coordinates [B,T,6,H,W], cut3r_torch.ray_map)."""
    imgs, selfs, crosses, valids, poses, raymaps = [], [], [], [], [], []
    for frames, depth, c2w, k in windows:
        T, H, W = depth.shape
        fx, fy, cx, cy = (float(v) for v in k)
        u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)  # [H, W, 3]
        X = depth[..., None] * rays[None]  # own camera frame
        rel = np.linalg.inv(c2w[0].astype(np.float64))[None] @ c2w.astype(np.float64)  # T_0⁻¹ T_i
        Q = np.einsum("tij,thwj->thwi", rel[:, :3, :3], X) + rel[:, None, None, :3, 3]
        imgs.append((frames.astype(np.float32) / 255.0 - 0.5) / 0.5)
        selfs.append(X)
        crosses.append(Q)
        valids.append(depth > 0)
        poses.append(np.stack([pose_encoding(r) for r in rel]))
        if with_rays:
            K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
            raymaps.append(torch.from_numpy(np.stack([cut3r_torch.ray_map(r, K, H, W) for r in rel])))
    img = torch.from_numpy(np.stack(imgs)).permute(0, 1, 4, 2, 3).contiguous()
    f = lambda a: torch.from_numpy(np.stack(a).astype(np.float32))  # noqa: E731
    out = img, f(selfs), f(crosses), torch.from_numpy(np.stack(valids)), f(poses)
    return out + (torch.stack(raymaps),) if with_rays else out


def pose_encoding(T):
    """4x4 camera-to-camera-0 -> [tx, ty, tz, qw, qx, qy, qz] with qw >= 0."""
    R = T[:3, :3]
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    q = np.array([w, x, y, z])
    return np.concatenate([T[:3, 3], q / np.linalg.norm(q)])


# ---- loss ----------------------------------------------------------------------------------------------------------

def avg_dis(pts_list, valid):
    """Σ ‖p‖ / #valid over a group of [B,T,H,W,3] point maps sharing the mask valid [B,T,H,W] -> [B]."""
    m = valid.float()
    total = sum((p.norm(dim=-1) * m).sum(dim=(1, 2, 3)) for p in pts_list)
    return (total / (len(pts_list) * m.sum(dim=(1, 2, 3)) + 1e-8)).clamp(min=1e-3)


OUT_KEYS = ("pts3d_in_self_view", "conf_self", "pts3d_in_other_view", "conf", "camera_pose", "rgb")


def run_sequence(model, img, rays=None, queries=(), mem_frozen=None, burn_in=0, rule="cut3r", carry=None,
                 return_state=False):
    """The recurrent forward over img [B,T,3,H,W] (the given rule); stacked outputs [B, T, ...].
    queries: (t, j) pairs: after frame t's update, the state is read out (model.query) by frame j's camera (its ray
    map rays[:, j]); their outputs come back stacked [B, Q, ...] in the same order. mem_frozen [B] bool: those
    sequences' pose memory is never written (every pose read from its initial value). burn_in: the first frames run
    without gradients (truncated back-propagation) and return no outputs: the model learns to read a state and a
    memory that have taken many frames, at the cost of a forward pass for each. rule: how S is written (cut3r: S = Ŝ;
    ttt3r: S += β ⊙ (Ŝ − S), the gate the runs are evaluated with, its β differentiated through).
    carry: (S, mem) after earlier frames of the same sequence to start from (detached: truncated back-propagation)
    instead of the initial state. return_state: also return the final (S, mem), after the outputs."""
    S, mem = model.initial_state(img.shape[0]) if carry is None else (carry[0].detach(), carry[1].detach())
    mem0 = mem
    outs, qouts = [], {}
    for t in range(img.shape[1]):
        if mem_frozen is not None:
            mem = torch.where(mem_frozen[:, None, None], mem0, mem)
        first = t == 0 and carry is None
        if t < burn_in:
            with torch.no_grad():
                _, S, mem = model.step(img[:, t], S, mem, first, rule)
            continue
        o, S, mem = model.step(img[:, t], S, mem, first, rule)
        outs.append(o)
        for q, (tq, j) in enumerate(queries):
            if tq == t:
                m = torch.where(mem_frozen[:, None, None], mem0, mem) if mem_frozen is not None else mem
                qouts[q] = model.query(rays[:, j], S, m)
    pred = {k: torch.stack([o[k] for o in outs], 1) for k in OUT_KEYS}
    if return_state:
        return pred, (S, mem)
    if not queries:
        return pred
    return pred, {k: torch.stack([qouts[q][k] for q in range(len(queries))], 1) for k in OUT_KEYS}


def quaternion_product(a, b):
    """a ⊗ b of [..., 4] quaternions (w, x, y, z)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def relative_rotations(q, gap):
    """[B, T, 4] unit camera-to-world quaternions (w, x, y, z) -> [B, T - gap, 4]: the rotation of camera t in camera
    t - gap's frame, q̄_{t-gap} ⊗ q_t, with w >= 0 (one of ±q)."""
    r = quaternion_product(q[:, :-gap] * q.new_tensor([1.0, -1.0, -1.0, -1.0]), q[:, gap:])
    return torch.where(r[..., :1] < 0, -r, r)


def criterion(pred, img, gt_self, gt_cross, valid, pose_gt, alpha=0.2, metric=False, relative=(0.0, 8)):
    """metric: the prediction is divided by the ground truth's scale (CUT3R's '?avg_dis' on metric data: the model
    learns metric scale, so a query camera's ray map, in metres, and the predictions share one unit).
    relative (weight w, gap k): adds w · mean ‖rel_pred − rel_gt‖ over the window's frame pairs (t − k, t), rel the
    rotation of camera t in camera t − k's frame (relative_rotations): the change of view between frames, whatever
    the error of camera t − k itself (0: off; a window of k frames or fewer has no pair)."""
    s_gt = avg_dis([gt_self, gt_cross], valid)
    s_pr = s_gt if metric else avg_dis([pred["pts3d_in_self_view"], pred["pts3d_in_other_view"]], valid)
    g = lambda s: s[:, None, None, None, None]  # noqa: E731
    m = valid.float()
    n = m.sum(dim=(0, 2, 3)).clamp(min=1)  # [T]: valid pixels of view t over the batch

    def conf_term(pr, gt, conf):
        l = (pr / g(s_pr) - gt / g(s_gt)).norm(dim=-1)
        per_view = ((l * conf - alpha * torch.log(conf)) * m).sum(dim=(0, 2, 3)) / n
        return per_view.mean(), (l * m).sum() / m.sum().clamp(min=1)

    c_self, l_self = conf_term(pred["pts3d_in_self_view"], gt_self, pred["conf_self"])
    c_cross, l_cross = conf_term(pred["pts3d_in_other_view"], gt_cross, pred["conf"])
    pts = (c_self + c_cross) / 2 * 2.0
    pose = pred["camera_pose"]
    pose_l = ((pose[..., :3] / s_pr[:, None, None] - pose_gt[..., :3] / s_gt[:, None, None]).norm(dim=-1).mean()
              + (pose[..., 3:] - pose_gt[..., 3:]).norm(dim=-1).mean())
    rgb = ((pred["rgb"] - img.permute(0, 1, 3, 4, 2)) ** 2).mean()
    total = pts + pose_l + rgb
    parts = {"conf": pts.item(), "self": l_self.item(), "cross": l_cross.item(), "pose": pose_l.item(),
             "rgb": rgb.item()}
    weight, gap = relative
    if weight and pose.shape[1] > gap:
        rel = (relative_rotations(pose[..., 3:], gap) - relative_rotations(pose_gt[..., 3:], gap)).norm(dim=-1).mean()
        total = total + weight * rel
        parts["relative"] = rel.item()
    return total, {"loss": total.item(), **parts}


@torch.no_grad()
def validate(model, data, frames, metric=False):
    """Mean losses over fixed windows (frame 0 of each validation sequence) and the depth abs-rel of the self view
    after per-frame median scaling."""
    model.eval()
    rows, absrel = [], []
    for i in range(len(data.seqs)):
        img, gs, gc, valid, pg = collate([data.window(i, 0, frames, 1)])
        pred = run_sequence(model, img)
        rows.append(criterion(pred, img, gs, gc, valid, pg, metric=metric)[1])
        z, zg = pred["pts3d_in_self_view"][..., 2], gs[..., 2]
        for t in range(frames):
            v = valid[0, t] & (z[0, t] > 0)
            if v.sum() > 0:
                a, b = z[0, t][v], zg[0, t][v]
                a = a * (b.median() / a.median())
                absrel.append(((a - b).abs() / b).mean().item())
    model.train()
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    out["abs_rel"] = float(np.mean(absrel)) if absrel else float("nan")
    return out


# ---- curves --------------------------------------------------------------------------------------------------------

def write_svg(path, series, title, xlabel="step", log_y=True, bands=(), ylabel=""):
    """Line plot of {name: [(x, value)]}, y log-scaled (values <= 0 dropped) or linear, hand-written SVG; bands: shaded
    x ranges [(x0, x1, label)] (e.g. static segments)."""
    W, H, L, R, T, B = 720, 420, 70, 150, 40, 50
    ok = (lambda v: v > 0 and math.isfinite(v)) if log_y else math.isfinite  # noqa: E731
    fy = math.log10 if log_y else float
    pts = [(s, v) for vals in series.values() for s, v in vals if ok(v)]
    if not pts:
        return
    x0, x1 = min(s for s, _ in pts), max(max(s for s, _ in pts), min(s for s, _ in pts) + 1)
    y0, y1 = fy(min(v for _, v in pts)), fy(max(v for _, v in pts))
    if y1 - y0 < 1e-6:
        y0, y1 = y0 - 0.5, y1 + 0.5
    X = lambda s: L + (s - x0) / (x1 - x0) * (W - L - R)  # noqa: E731
    Y = lambda v: T + (y1 - fy(v)) / (y1 - y0) * (H - T - B)  # noqa: E731
    colors = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf", "#7f7f7f"]
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" font-size="12">',
           f'<rect width="{W}" height="{H}" fill="white"/>',
           f'<text x="{W / 2}" y="20" text-anchor="middle" font-size="14">{title}</text>',
           f'<rect x="{L}" y="{T}" width="{W - L - R}" height="{H - T - B}" fill="none" stroke="black"/>']
    ticks = ([m * 10.0 ** e for e in range(math.floor(y0), math.ceil(y1) + 1) for m in (1, 2, 5)] if log_y
             else [y0 + (y1 - y0) * i / 5 for i in range(6)])
    for v in ticks:
        if y0 - 1e-9 <= fy(v) <= y1 + 1e-9:
            out.append(f'<line x1="{L}" x2="{W - R}" y1="{Y(v):.1f}" y2="{Y(v):.1f}" stroke="#ddd"/>')
            out.append(f'<text x="{L - 5}" y="{Y(v) + 4:.1f}" text-anchor="end">{v:.3g}</text>')
    for i in range(6):
        s = x0 + (x1 - x0) * i / 5
        out.append(f'<text x="{X(s):.1f}" y="{H - B + 18}" text-anchor="middle">{s:.0f}</text>')
    out.append(f'<text x="{(L + W - R) / 2}" y="{H - 12}" text-anchor="middle">{xlabel}</text>')
    if ylabel:
        out.append(f'<text x="14" y="{(T + H - B) / 2}" text-anchor="middle" '
                   f'transform="rotate(-90 14 {(T + H - B) / 2})">{ylabel}</text>')
    for b0, b1, label in bands:
        a, b = X(max(b0, x0)), X(min(b1, x1))
        if b > a:
            out.append(f'<rect x="{a:.1f}" y="{T}" width="{b - a:.1f}" height="{H - T - B}" fill="#999" opacity="0.18"/>')
            out.append(f'<text x="{(a + b) / 2:.1f}" y="{T + 14}" text-anchor="middle" fill="#555">{label}</text>')
    for i, (name, vals) in enumerate(series.items()):
        c = colors[i % len(colors)]
        good = [(s, v) for s, v in vals if ok(v)]
        if len(good) > 1:
            d = " ".join(f"{X(s):.1f},{Y(v):.1f}" for s, v in good)
            out.append(f'<polyline points="{d}" fill="none" stroke="{c}" stroke-width="1.5"/>')
        elif good:
            out.append(f'<circle cx="{X(good[0][0]):.1f}" cy="{Y(good[0][1]):.1f}" r="3" fill="{c}"/>')
        out.append(f'<line x1="{W - R + 10}" x2="{W - R + 30}" y1="{T + 10 + 18 * i}" y2="{T + 10 + 18 * i}" '
                   f'stroke="{c}" stroke-width="2"/>')
        out.append(f'<text x="{W - R + 35}" y="{T + 14 + 18 * i}">{name}</text>')
    out.append("</svg>")
    with open(path + ".tmp", "w") as f:
        f.write("\n".join(out) + "\n")
    os.replace(path + ".tmp", path)


def smooth(vals, k=20):
    """Running mean over windows of k logged points."""
    out = []
    for i in range(len(vals)):
        w = vals[max(0, i - k + 1):i + 1]
        out.append((vals[i][0], sum(v for _, v in w) / len(w)))
    return out


# ---- main ----------------------------------------------------------------------------------------------------------

WRITE_OUTPUTS = ("attn.proj", "cross_attn.proj", "mlp.fc2")  # the residual branches of a DecoderBlock


def memory_write_outputs(model):
    """The last layer's weights and biases of every residual branch of the pose memory's write blocks."""
    return [p for name, p in model.pose_retriever.write_blocks.named_parameters()
            if name.split(".", 1)[1].rsplit(".", 1)[0] in WRITE_OUTPUTS]


def silence_memory_writes(model):
    """Zeroes memory_write_outputs: each write block then returns its input unchanged (x + 0), so
    update_mem(mem, ...) = mem and the memory holds its initial value."""
    with torch.no_grad():
        for p in memory_write_outputs(model):
            p.zero_()


def memory_writes_silent(model):
    return all(not p.any() for p in memory_write_outputs(model))


def lr_at(step, args):
    if step < args.warmup:
        return args.lr * (step + 1) / args.warmup
    p = (step - args.warmup) / max(1, args.steps - args.warmup)
    return args.min_lr + (args.lr - args.min_lr) * 0.5 * (1 + math.cos(math.pi * min(1.0, p)))


def save_state(path, model, opt, step, history, args):
    tmp = path + ".tmp"
    torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step, "history": history,
                "config": model.c.raw, "args": vars(args)}, tmp)
    os.replace(tmp, path)


def export(model, out, img_hw, step):
    """OUT/model.pth in the released checkpoint layout, then OUT/model/ through tools/convert_checkpoint.py."""
    ckpt = os.path.join(out, "model.pth")
    model.save_checkpoint(ckpt, img_hw, {"epoch": step})
    subprocess.run([sys.executable, os.path.join(os.path.dirname(HERE), "tools", "convert_checkpoint.py"), ckpt,
                    "--out", os.path.join(out, "model"), "--force", "--quiet"], check=True)
    if model.c.ray_heads != 16:
        # The released constructor has no ray-encoder head count (upstream hardcodes 16): record the model's own.
        path = os.path.join(out, "model", "config.json")
        with open(path) as f:
            cfg = json.load(f)
        cfg["model"]["ray_enc_num_heads"] = model.c.ray_heads
        with open(path + ".tmp", "w") as f:
            json.dump(cfg, f, indent=1)
        os.replace(path + ".tmp", path)
    print(f"wrote {ckpt} and {os.path.join(out, 'model')}/ (step {step})", flush=True)


def argument_parser():
    """train.py's command line (train/model_card.py reads recorded commands with it)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="folder of training seed_*.safetensors")
    ap.add_argument("--val", help="folder of validation seed_*.safetensors")
    ap.add_argument("--out", required=True, help="output folder (resumed from OUT/last.pth when present)")
    ap.add_argument("--preset", choices=sorted(PRESETS), default="small")
    ap.add_argument("--steps", type=int, default=2500, help="optimiser steps (the shipped model: 2500)")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--frames", type=int, default=8, help="frames per training window")
    ap.add_argument("--frames-schedule", help="a curriculum of window lengths, STEP:FRAMES,... (e.g. 0:12,250:24,600:32;"
                    " overrides --frames from each STEP on)")
    ap.add_argument("--max-stride", type=int, default=2, help="windows take every s-th frame, s drawn in [--min-stride, "
                    "this]")
    ap.add_argument("--min-stride", type=int, default=1, help="the smallest stride drawn (a window of --chunks x --frames "
                    "at a large stride spans more of a sequence: the camera turns further from the window's first "
                    "frame; 0, with --stride-per-frame: some frames repeat the one before, a pause of the camera)")
    ap.add_argument("--stride-per-frame", action="store_true", help="draw the stride afresh for every frame of a "
                    "window (irregular steps: a window spans as far as at the mean stride, and the camera's step "
                    "from one frame to the next varies within it)")
    ap.add_argument("--reverse-share", type=float, default=0.0, help="share of the windows played backwards (drawn per "
                    "window from the seed and the step): the camera travels its path the other way, so that the "
                    "direction of a turn has to come from the images, not from the direction every path takes")
    ap.add_argument("--revisit-share", type=float, default=0.0, help="share of the windows that turn back half-way "
                    "or later and come back the way they came (drawn per window from the seed and the step): the "
                    "camera returns to what S has seen, so that its pose has to come from S, not from the count of "
                    "frames")
    ap.add_argument("--queries", type=int, default=0, help="ray-map queries per window: after a random frame t >= 1, "
                    "the state is read out by the camera of a random frame j <= t and supervised with frame j's "
                    "points, pose and colours (CUT3R's ray-map views); needs --metric")
    ap.add_argument("--mem-dropout", type=float, default=0.0, help="probability that a window's pose memory is never "
                    "written, so that the pose must come from the state")
    ap.add_argument("--metric", action="store_true", help="treat the data as metric: predictions share the ground "
                    "truth's scale normalisation (CUT3R on metric datasets)")
    ap.add_argument("--burn-in", type=int, default=0, help="frames run before each window without gradients "
                    "(their poses still anchor the window: points and poses are supervised in the first burn-in "
                    "frame's coordinates)")
    ap.add_argument("--burn-in-max", type=int, default=None, help="draw each step's burn-in uniformly in "
                    "[--burn-in, this] (a mix of windows that start the sequence and windows that read a state of "
                    "up to this many frames)")
    ap.add_argument("--chunks", type=int, default=1, help="truncated back-propagation through time: each step draws "
                    "a window of CHUNKS x --frames frames (after the burn-in) and trains on its chunks in order, one "
                    "optimiser update per chunk, each chunk starting from the state and memory the previous one left "
                    "(detached); all of them supervised in the window's first frame's coordinates")
    ap.add_argument("--short-data", help="a second folder of training sequences for single windows: a --short-share of "
                    "the steps trains one --frames window from it (no chunks, no burn-in), the rest train as the other "
                    "options say; e.g. the lower-frame-rate data of an earlier stage beside chunked windows")
    ap.add_argument("--short-share", type=float, default=0.0, help="share of the steps drawn from --short-data "
                    "(decided per step from the seed and the step)")
    ap.add_argument("--short-frames", type=int, help="frames of a --short-data window (default: --frames)")
    ap.add_argument("--short-chunks", type=int, default=1, help="a --short-data step trains a window of this many "
                    "--short-frames chunks, one update per chunk as --chunks does (1: a single window)")
    ap.add_argument("--short-max-stride", type=int, help="largest stride of a --short-data window (default: "
                    "--max-stride)")
    ap.add_argument("--relative-rotation", type=float, default=0.0, help="weight of a loss on the rotation between "
                    "frames --relative-gap apart (each camera in the frame of the one before it; 0: off)")
    ap.add_argument("--relative-gap", type=int, default=8, help="frames between the two cameras of --relative-rotation")
    ap.add_argument("--rule", choices=("cut3r", "ttt3r"), default="cut3r", help="how the training windows write S "
                    "(cut3r: S = Ŝ, CUT3R's training; ttt3r: S += β ⊙ (Ŝ − S), the rule the diagnosis runs with)")
    ap.add_argument("--current-queries", type=float, default=0.0, help="share of the queries that read the state by "
                    "the camera of the frame just written (the rest: a random earlier frame)")
    ap.add_argument("--constant-pose-memory", action="store_true", help="zero the residual outputs of the pose "
                    "memory's write blocks and train none of their weights: the memory keeps its initial value in "
                    "every frame (exactly, in every port), so S is the only path from earlier frames to the outputs")
    ap.add_argument("--train-only", help="comma-separated parameter-name prefixes: only those parameters are trained, "
                    "every other one keeps its value (e.g. downstream_head.proj, the self-view head: a polish of "
                    "the depth that leaves the state, the poses and the world points as they are)")
    ap.add_argument("--init", help="model folder to start from (fine-tuning; ignored when OUT/last.pth exists)")
    ap.add_argument("--state-size", type=int, default=0, help="state tokens N (0: the preset's or --init's); with "
                    "--init, N = (k w)^2 for the init's w x w grid: each initial state token is copied to a k x k "
                    "block of the larger grid (a larger state that starts from what the smaller one learned)")
    ap.add_argument("--ray-heads", type=int, default=0, help="heads of the ray-map encoder (0: the config's; the "
                    "upstream 16 need enc_embed_dim a multiple of 64)")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--min-lr", type=float, default=1e-5)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (small preset on 2 cores: 1 thread 0.54 "
                    "steps/s, 2 threads 0.50: the model is too small to split)")
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--save-every", type=int, default=200)
    ap.add_argument("--val-every", type=int, default=500)
    ap.add_argument("--no-export", action="store_true", help="skip OUT/model.pth and OUT/model/ at the end")
    ap.add_argument("--stop-after", type=int, help="stop (checkpointed) after this step, as an interrupted run would; "
                    "the schedule still follows --steps")
    ap.add_argument("--export-only", action="store_true",
                    help="export OUT/last.pth as it stands (a run in progress, or stopped) and exit; trains nothing")
    return ap


def main(argv=None):
    ap = argument_parser()
    args = ap.parse_args(argv)
    if args.queries and not args.metric:
        ap.error("--queries needs --metric (a query camera's ray map is in the data's units)")
    if args.state_size < 0:
        ap.error(f"--state-size {args.state_size}: expected a count of tokens (0: the preset's or --init's)")
    if args.chunks < 1:
        ap.error(f"--chunks {args.chunks}: expected at least 1")
    if args.chunks > 1 and (args.queries or args.mem_dropout):
        ap.error("--chunks does not combine with --queries or --mem-dropout")
    if (args.short_data is None) != (args.short_share == 0.0) or not 0.0 <= args.short_share <= 1.0:
        ap.error(f"--short-data and --short-share go together, the share in [0, 1] (got {args.short_share})")
    if args.short_data is None and (args.short_frames or args.short_max_stride or args.short_chunks != 1):
        ap.error("--short-frames, --short-chunks and --short-max-stride need --short-data")
    if args.short_chunks < 1 or (args.short_frames is not None and args.short_frames < 2) or \
            (args.short_max_stride is not None and args.short_max_stride < 1):
        ap.error(f"--short-chunks {args.short_chunks} --short-frames {args.short_frames} --short-max-stride "
                 f"{args.short_max_stride}: expected at least 1 chunk, 2 frames and a stride of 1")
    if not 0.0 <= args.revisit_share <= 1.0:
        ap.error(f"--revisit-share {args.revisit_share}: expected a share in [0, 1]")
    if not 0.0 <= args.reverse_share <= 1.0:
        ap.error(f"--reverse-share {args.reverse_share}: expected a share in [0, 1]")
    if args.relative_rotation < 0 or args.relative_gap < 1:
        ap.error(f"--relative-rotation {args.relative_rotation} --relative-gap {args.relative_gap}: expected a weight "
                 ">= 0 and a gap >= 1")
    lowest = 0 if args.stride_per_frame else 1
    if not (lowest <= args.min_stride <= args.max_stride and args.max_stride >= 1):
        ap.error(f"--min-stride {args.min_stride} --max-stride {args.max_stride}: expected {lowest} <= --min-stride "
                 "<= --max-stride and --max-stride >= 1 (a stride of 0 repeats a frame: only with --stride-per-frame)")
    if args.burn_in_max is not None and args.burn_in_max < args.burn_in:
        ap.error(f"--burn-in-max {args.burn_in_max} is below --burn-in {args.burn_in}")
    schedule = [(0, args.frames)] + sorted(tuple(int(v) for v in item.split(":"))
                                           for item in (args.frames_schedule.split(",") if args.frames_schedule else []))
    frames_at = lambda k: [f for s0, f in schedule if s0 <= k][-1]  # noqa: E731
    rel = (args.relative_rotation, args.relative_gap)
    shortest = min([f for _, f in schedule] + [args.short_frames or args.frames])
    if args.relative_rotation and shortest <= args.relative_gap:
        ap.error(f"--relative-gap {args.relative_gap}: expected fewer than the frames of every window ({shortest})")
    torch.set_num_threads(args.threads)
    os.makedirs(args.out, exist_ok=True)
    data = Sequences(args.data)
    short = Sequences(args.short_data) if args.short_data else None
    if short is not None and (short.H, short.W) != (data.H, data.W):
        raise SystemExit(f"train.py: --short-data {args.short_data}: images of {short.H}x{short.W}, expected "
                         f"{data.H}x{data.W} as in --data")
    last = os.path.join(args.out, "last.pth")
    if args.export_only:
        if not os.path.exists(last):
            raise SystemExit(f"train.py: --export-only: no {last}")
        ck = torch.load(last, map_location="cpu")
        model = cut3r_torch.CUT3R(ck["config"])
        model.load_state_dict(ck["model"])
        export(model, args.out, (data.H, data.W), ck["step"])
        return
    val = Sequences(args.val) if args.val else None

    if os.path.exists(last):
        ck = torch.load(last, map_location="cpu")
        model = cut3r_torch.CUT3R(ck["config"])
        model.load_state_dict(ck["model"])
        step, history = ck["step"], ck["history"]
        print(f"resumed {last} at step {step}", flush=True)
    else:
        if args.init:
            with open(os.path.join(args.init, "config.json")) as f:
                cfg = json.load(f)["model"]
        else:
            cfg = model_config(args.preset)
        if args.ray_heads:
            cfg["ray_enc_num_heads"] = args.ray_heads
        init_state = cfg["state_size"]
        if args.state_size:
            cfg["state_size"] = args.state_size
            cfg.pop("state_pos_grid_width", None)
        model = cut3r_torch.CUT3R(cfg)
        init_weights(model, args.seed)
        if args.init:
            arrays = safetensors_np.read(os.path.join(args.init, "weights.safetensors"))
            if cfg["state_size"] != init_state:
                try:
                    arrays["register_tokens.weight"] = widen_state(arrays["register_tokens.weight"],
                                                                   cfg["state_size"])
                except ValueError as e:
                    raise SystemExit(f"train.py: --state-size {args.state_size} from {args.init}: {e}")
            model.load_arrays(arrays)
            print(f"initialised from {args.init}", flush=True)
        step, history = 0, {"train": [], "val": []}
        ck = None
        if args.constant_pose_memory:
            silence_memory_writes(model)
    model.train()
    unused = ("masked_",) if args.queries else ("patch_embed_ray_map", "enc_blocks_ray_map", "enc_norm_ray_map",
                                                 "masked_")
    if args.constant_pose_memory:
        if not memory_writes_silent(model):
            raise SystemExit(f"train.py: --constant-pose-memory: {last} has pose-memory writes that are not zero "
                             "(it was trained without the flag)")
        unused += ("pose_retriever.write_blocks",)
    params = [p for n, p in model.named_parameters() if not n.startswith(unused)]
    if args.train_only:
        only = tuple(args.train_only.split(","))
        for prefix in only:
            if not any(n.startswith(prefix) for n, _ in model.named_parameters()):
                raise SystemExit(f"train.py: --train-only {prefix}: no parameter starts with it (expected a prefix of "
                                 f"a state_dict name, e.g. downstream_head.proj)")
        for n, p in model.named_parameters():
            p.requires_grad_(n.startswith(only))
        params = [p for p in params if p.requires_grad]
    decay = [p for p in params if p.ndim >= 2]
    no_decay = [p for p in params if p.ndim < 2]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": 0.05}, {"params": no_decay, "weight_decay": 0.0}],
                            lr=args.lr, betas=(0.9, 0.95))
    if ck is not None:
        opt.load_state_dict(ck["optimizer"])
    n_params = sum(p.numel() for p in params)
    print(f"model {args.preset}: {n_params:,} trained parameters; data {len(data.seqs)} sequences of {data.T} frames "
          f"at {data.W}x{data.H}; batch {args.batch} x {schedule} (step: frames) frames, {args.queries} queries, "
          f"memory dropout {args.mem_dropout}{', constant pose memory' if args.constant_pose_memory else ''}"
          + (f"; only {args.train_only} trained" if args.train_only else "")
          + (f"; a {args.short_share:g} share of the steps from {len(short.seqs)} sequences of {short.T} frames "
             f"({args.short_data}: {args.short_chunks} x {args.short_frames or args.frames} frames)"
             if short is not None else "") + f"; {args.threads} threads", flush=True)

    def update(loss, parts, where):
        """One optimiser step on loss; a loss that is not finite stops the run (where: the step, for the message)."""
        if not math.isfinite(parts["loss"]):
            raise SystemExit(f"train.py: loss is {parts['loss']} at {where}; stopping (last good: {last})")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()

    def train_chunks(windows, B0, F, chunks):
        """--chunks: burn-in without gradients, then one update per chunk of F frames, the state carried between
        chunks. -> the chunks' mean loss parts."""
        img, gs, gc, valid, pg = collate(windows)
        carry = None
        if B0:
            with torch.no_grad():
                _, carry = run_sequence(model, img[:, :B0], rule=args.rule, return_state=True)
        chunk_parts = []
        for c in range(chunks):
            w = slice(B0 + c * F, B0 + (c + 1) * F)
            pred, carry = run_sequence(model, img[:, w], rule=args.rule, carry=carry, return_state=True)
            loss, parts = criterion(pred, img[:, w], gs[:, w], gc[:, w], valid[:, w], pg[:, w], metric=args.metric,
                                    relative=rel)
            update(loss, parts, f"step {step}, chunk {c}")
            chunk_parts.append(parts)
        return {k: float(np.mean([p[k] for p in chunk_parts])) for k in chunk_parts[0]}

    t_log, c_log, s_log = time.time(), time.process_time(), step
    acc = []
    stop = min(args.steps, args.stop_after) if args.stop_after else args.steps
    while step < stop:
        rng = np.random.default_rng([args.seed, step])
        F_t = frames_at(step)
        # a step from --short-data: its own draw, so that the other steps' windows do not depend on the share
        from_short = short is not None and np.random.default_rng([args.seed, step, 1]).random() < args.short_share
        for g in opt.param_groups:
            g["lr"] = lr_at(step, args)
        # the step's chunk length and count: --short-chunks chunks of --short-frames for a short step (no burn-in)
        F, chunks = (args.short_frames or F_t, args.short_chunks) if from_short else (F_t, args.chunks)
        if from_short:
            B0, windows = 0, short.windows(rng, args.batch, chunks * F, args.short_max_stride or args.max_stride)
        else:
            B0 = args.burn_in if args.burn_in_max is None else int(rng.integers(args.burn_in, args.burn_in_max + 1))
            windows = data.windows(rng, args.batch, B0 + chunks * F, args.max_stride, args.min_stride,
                                   args.stride_per_frame)
        windows = some_played_backwards(some_revisiting(windows, args.revisit_share, args.seed, step),
                                        args.reverse_share, args.seed, step)
        chunked = chunks > 1
        if chunked:
            parts = train_chunks(windows, B0, F, chunks)
        elif args.queries or args.mem_dropout or B0:
            img, gs, gc, valid, pg, rays = collate(windows, with_rays=True)
            qs = [(int(t), int(t) if rng.random() < args.current_queries else int(rng.integers(0, t + 1)))
                  for t in sorted(rng.integers(max(1, B0), img.shape[1], size=args.queries))]
            frozen = torch.from_numpy(rng.random(args.batch) < args.mem_dropout)
            out = run_sequence(model, img, rays, qs, frozen, burn_in=B0, rule=args.rule)
            pred, qpred = out if qs else (out, None)
            w = slice(B0, None)
            loss, parts = criterion(pred, img[:, w], gs[:, w], gc[:, w], valid[:, w], pg[:, w], metric=args.metric,
                                    relative=rel)
            if qs:
                j = torch.tensor([q[1] for q in qs])
                qloss, qparts = criterion(qpred, img[:, j], gs[:, j], gc[:, j], valid[:, j], pg[:, j], metric=True)
                loss = loss + qloss
                parts["loss"] = loss.item()
                parts["query"] = qparts["loss"]
                parts["query_cross"] = qparts["cross"]
        else:
            img, gs, gc, valid, pg = collate(windows)
            pred = run_sequence(model, img, rule=args.rule)
            loss, parts = criterion(pred, img, gs, gc, valid, pg, metric=args.metric, relative=rel)
        if not chunked:
            update(loss, parts, f"step {step}")
        step += 1
        acc.append(parts)
        if step % args.log_every == 0 or step == args.steps:
            mean = {k: float(np.mean([a[k] for a in acc])) for k in acc[0]}
            history["train"].append([step, mean])
            rate = (step - s_log) / (time.time() - t_log)
            cpu = (time.process_time() - c_log) / (step - s_log)
            q = f"query {mean['query']:.4f} (cross {mean['query_cross']:.4f})  " if "query" in mean else ""
            q += f"relative {mean['relative']:.4f}  " if "relative" in mean else ""
            print(f"step {step:6d}/{args.steps}  loss {mean['loss']:.4f}  conf {mean['conf']:.4f}  self {mean['self']:.4f}  "
                  f"cross {mean['cross']:.4f}  pose {mean['pose']:.4f}  rgb {mean['rgb']:.4f}  {q}lr {lr_at(step - 1, args):.2e}  "
                  f"{rate:.3f} steps/s  {cpu:.2f} cpu-s/step", flush=True)
            t_log, c_log, s_log, acc = time.time(), time.process_time(), step, []
        if val is not None and (step % args.val_every == 0 or step == args.steps):
            v = validate(model, val, F_t, metric=args.metric)
            history["val"].append([step, v])
            print(f"val  {step:6d}  loss {v['loss']:.4f}  self {v['self']:.4f}  cross {v['cross']:.4f}  "
                  f"pose {v['pose']:.4f}  abs_rel {v['abs_rel']:.4f}", flush=True)
        if step % args.save_every == 0 or step == stop:
            save_state(last, model, opt, step, history, args)
            tr = history["train"]
            series = {k: smooth([(s, m[k]) for s, m in tr if k in m])
                      for k in ("loss", "self", "cross", "pose", "rgb", "query")}
            series = {k: v for k, v in series.items() if v}
            for k in ("loss", "abs_rel"):
                series[f"val {k}"] = [(s, m[k]) for s, m in history["val"]]
            write_svg(os.path.join(args.out, "loss.svg"), series, f"CUT3R {args.preset}: training loss (running mean)")
    if step < args.steps:
        print(f"stopped at step {step} of {args.steps}; run the same command again to resume", flush=True)
        return
    with open(os.path.join(args.out, "history.json"), "w") as f:
        json.dump(history, f)
    if not args.no_export:
        export(model, args.out, (data.H, data.W), step)


if __name__ == "__main__":
    main()
