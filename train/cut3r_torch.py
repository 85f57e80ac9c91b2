"""CUT3R (ARCroco3DStereo, recurrent inference) in PyTorch, with the parameter names and shapes of the released checkpoints.

One frame t, batch-first ([B, n, C] tokens), float32 (README of the golden sets, reference/model/network.hpp):
    encoder     feat = enc_norm(ViT(patch_embed(img)));  g = mean_k feat;  q, k rounded to fp16 around the encoder RoPE
    query       a camera's ray map [6, H, W] (ray_map) instead of the image: feat = enc_norm_ray_map(ViT_ray(
                patch_embed_ray_map(rays))) (float32 RoPE), pose_in = inquire(g, mem), the decoder against S and the heads;
                S and mem are not written (upstream ARCroco3DStereo.inference_step)
    pose token  pose_in = pose_token (first frame of a chunk) | inquire(g, mem)
    decoder     img_0 = [pose_in; decoder_embed(feat)] at positions [(-1,-1); pos], state_0 = S; for l = 1..L
                state_l = Blk_s(state_{l-1}, img_{l-1}), img_l = Blk_i(img_{l-1}, state_{l-1});
                Ŝ = dec_norm_state(state_L), dec_L = dec_norm(img_L), pose_out = dec_L[0]
    memory      mem' = write_blocks(mem, [proj_q(g), pose_out]);  inquire(g, mem) = read_blocks([proj_q(g), masked_token], mem)[D:]
    heads       camera_pose = postprocess_pose(Mlp(pose_out)); cross = final_transform(dec_L[1:], pose_out);
                linear or DPT head -> pts3d_in_self_view / conf_self (own camera), rgb, pts3d_in_other_view / conf
    update      S_t = S_{t-1} + G ⊙ (Ŝ_t − S_{t-1});  cut3r: G = u;  ttt3r: G = u·β from frame 1 on,
                β_j = σ(mean over layers, heads and the 1+K keys of the state stream's cross-attention logits)
RoPE2D (cuRoPE2D): head dim hd, Q = hd/4, inv_freq_i = 1/base^(i/Q); dims [0, hd/2) rotate by pos_y, [hd/2, hd) by pos_x,
pairs (j, j+Q): u' = u cos − v sin, v' = v cos + u sin; negative positions allowed (pose token at (-1, -1)).

Dependencies: torch and numpy. Model folders (config.json + weights.safetensors) load through safetensors_np.
"""

import json
import math
import os
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import safetensors_np  # noqa: E402


# ---- configuration -------------------------------------------------------------------------------------------------

class Config:
    """The "model" section of config.json (the keys reference/model/config.cpp reads)."""

    def __init__(self, m):
        self.raw = m
        self.E, self.enc_depth, self.enc_heads = m["enc_embed_dim"], m["enc_depth"], m["enc_num_heads"]
        self.D, self.dec_depth, self.dec_heads = m["dec_embed_dim"], m["dec_depth"], m["dec_num_heads"]
        self.state_heads = m["state_dec_num_heads"]
        self.N, self.M, self.patch = m["state_size"], m["local_mem_size"], m["patch_size"]
        self.state_pe = m.get("state_pe", "2d")
        self.ray_enc_depth = m.get("ray_enc_depth", 2)
        # upstream hard-codes 16 heads (src/dust3r/model.py ARCroco3DStereo.__init__, enc_blocks_ray_map); cuRoPE2D needs
        # a head dim divisible by 4, so a narrow model records its own count (checked when a ray map is encoded)
        self.ray_heads = int(m.get("ray_enc_num_heads", 16))
        self.rope_base = float(m.get("rope", {}).get("base", 100.0))
        self.enc_fp16 = bool(m.get("encoder_qk_fp16_around_rope", True))
        self.mlp_ratio = m.get("mlp_ratio", 4)
        self.eps = float(m.get("layernorm_eps", 1e-6))
        pr = m["pose_retriever"]
        self.P, self.pr_heads = pr["dim"], pr["num_heads"]
        self.pr_write, self.pr_read, self.pr_mlp = pr.get("write_blocks", 2), pr.get("read_blocks", 2), pr.get("mlp_ratio", 4)
        self.head_type = m["head_type"]
        conf = m.get("conf_mode", ["exp", 1, "inf"])
        self.conf_vmin, self.conf_vmax = float(conf[1]), float(conf[2])
        self.rgb_head = bool(m.get("rgb_head", True))
        ft = m.get("final_transform", {})
        self.ft_blocks, self.ft_heads = ft.get("blocks", 2), ft.get("num_heads", self.dec_heads)
        self.ft_mlp = ft.get("mlp_ratio", 4)
        self.pose_hidden = m.get("pose_head_mlp", {}).get("hidden", 4 * self.D)
        self.lin_hidden = m.get("linear_head", {}).get("mlp_hidden", 4 * self.D)
        if self.head_type == "dpt":
            d = m["dpt_head"]
            self.dpt_F, self.dpt_last, self.dpt_layers = d["feature_dim"], d["last_dim"], list(d["layer_dims"])
            self.dpt_hooks = list(d.get("hooks", [0, self.dec_depth // 2, 3 * self.dec_depth // 4, self.dec_depth]))
            nc = d.get("num_channels", {})
            self.dpt_channels = {k: nc.get(k, v) for k, v in (("dpt_self", 4), ("dpt_cross", 4), ("dpt_rgb", 3))}
        elif self.head_type != "linear":
            raise ValueError(f"head_type {self.head_type!r}: expected linear or dpt")
        if self.P != 2 * self.D:
            raise ValueError(f"pose_retriever.dim {self.P} must be 2 * dec_embed_dim = {2 * self.D}")

    def state_positions(self):
        """[N, 2] int64: 2d (i // w, i % w) with w = int(sqrt N), +1 if odd; 1d (i, i)."""
        i = torch.arange(self.N)
        if self.state_pe == "2d":
            w = int(math.isqrt(self.N))
            w = w + 1 if w % 2 == 1 else w
            return torch.stack([i // w, i % w], 1)
        return torch.stack([i, i], 1)


# ---- pieces --------------------------------------------------------------------------------------------------------

def rope2d(x, pos, base, fp16=False):
    """x [B, H, n, hd], pos [n, 2] int64 -> rotated x (cuRoPE2D; fp16: input and result rounded to binary16)."""
    hd = x.shape[-1]
    q = hd // 4
    inv = 1.0 / torch.pow(torch.tensor(base, dtype=torch.float32), torch.arange(q, dtype=torch.float32) / q)
    if fp16:
        x = x.half().float()
    halves = []
    for h in range(2):
        ang = pos[:, h].float()[:, None] * inv[None, :]  # [n, q]
        c, s = torch.cos(ang), torch.sin(ang)
        t = x[..., h * (hd // 2):(h + 1) * (hd // 2)]
        u, v = t[..., :q], t[..., q:]
        halves += [u * c - v * s, v * c + u * s]
    y = torch.cat(halves, -1)
    return y.half().float() if fp16 else y


def attend(q, k, v):
    """softmax(q kᵀ · hd^-½) v per head; also returns the scaled logits. q [B,H,n,hd], k, v [B,H,m,hd]."""
    logits = (q @ k.transpose(-2, -1)) * (q.shape[-1] ** -0.5)
    return logits.softmax(-1) @ v, logits


def split_heads(x, heads):
    B, n, C = x.shape
    return x.reshape(B, n, heads, C // heads).transpose(1, 2)


def merge_heads(x):
    B, H, n, hd = x.shape
    return x.transpose(1, 2).reshape(B, n, H * hd)


class Mlp(nn.Module):
    def __init__(self, i, h, o):
        super().__init__()
        self.fc1, self.act, self.fc2 = nn.Linear(i, h), nn.GELU(), nn.Linear(h, o)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class Attention(nn.Module):
    def __init__(self, dim, heads, rope_base, fp16=False):
        super().__init__()
        self.qkv, self.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        self.heads, self.base, self.fp16 = heads, rope_base, fp16

    def forward(self, x, pos):
        B, n, C = x.shape
        qkv = self.qkv(x).reshape(B, n, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        if pos is not None:
            q, k = rope2d(q, pos, self.base, self.fp16), rope2d(k, pos, self.base, self.fp16)
        o, _ = attend(q, k, v)
        return self.proj(merge_heads(o))


class CrossAttention(nn.Module):
    def __init__(self, dim, heads, rope_base):
        super().__init__()
        self.projq, self.projk, self.projv, self.proj = (nn.Linear(dim, dim) for _ in range(4))
        self.heads, self.base = heads, rope_base

    def forward(self, x, y, xpos, ypos, want_logits=False):
        q, k, v = (split_heads(f(t), self.heads) for f, t in ((self.projq, x), (self.projk, y), (self.projv, y)))
        if xpos is not None:
            q = rope2d(q, xpos, self.base)
        if ypos is not None:
            k = rope2d(k, ypos, self.base)
        o, logits = attend(q, k, v)
        return self.proj(merge_heads(o)), (logits if want_logits else None)


def layer_norm(dim, eps):
    return nn.LayerNorm(dim, eps=eps)


class Block(nn.Module):
    """Encoder block: x += Attn(LN1 x); x += Mlp(LN2 x)."""

    def __init__(self, dim, heads, ratio, eps, base, fp16):
        super().__init__()
        self.norm1, self.attn = layer_norm(dim, eps), Attention(dim, heads, base, fp16)
        self.norm2, self.mlp = layer_norm(dim, eps), Mlp(dim, dim * ratio, dim)

    def forward(self, x, pos):
        x = x + self.attn(self.norm1(x), pos)
        return x + self.mlp(self.norm2(x))


class DecoderBlock(nn.Module):
    """x += Attn(LN1 x); y' = LN_y y; x += Cross(LN2 x, y'); x += Mlp(LN3 x)."""

    def __init__(self, dim, heads, ratio, eps, base):
        super().__init__()
        self.norm1, self.attn = layer_norm(dim, eps), Attention(dim, heads, base)
        self.cross_attn = CrossAttention(dim, heads, base)
        self.norm2, self.norm3 = layer_norm(dim, eps), layer_norm(dim, eps)
        self.mlp, self.norm_y = Mlp(dim, dim * ratio, dim), layer_norm(dim, eps)

    def forward(self, x, y, xpos, ypos, want_logits=False):
        x = x + self.attn(self.norm1(x), xpos)
        c, logits = self.cross_attn(self.norm2(x), self.norm_y(y), xpos, ypos, want_logits)
        x = x + c
        return x + self.mlp(self.norm3(x)), logits


class ModLN(nn.Module):
    """LN(x) (1 + scale) + shift, [shift, scale] = Linear(SiLU(mod))."""

    def __init__(self, dim, eps):
        super().__init__()
        self.norm = nn.LayerNorm(dim, eps=eps)
        self.mlp = nn.Sequential(nn.SiLU(), nn.Linear(dim, 2 * dim))

    def forward(self, x, mod):
        shift, scale = self.mlp(mod).chunk(2, -1)
        return self.norm(x) * (1 + scale[:, None]) + shift[:, None]


class ConditionModulationBlock(nn.Module):
    def __init__(self, dim, heads, ratio, eps, base):
        super().__init__()
        self.norm1, self.attn = ModLN(dim, eps), Attention(dim, heads, base)
        self.norm2, self.mlp = ModLN(dim, eps), Mlp(dim, dim * ratio, dim)

    def forward(self, x, mod, pos):
        x = x + self.attn(self.norm1(x, mod), pos)
        return x + self.mlp(self.norm2(x, mod))


class PatchEmbed(nn.Module):
    def __init__(self, ch, dim, p):
        super().__init__()
        self.proj = nn.Conv2d(ch, dim, p, p)

    def forward(self, img):
        return self.proj(img).flatten(2).transpose(1, 2)  # [B, K, E], row-major over the grid


class PoseRetriever(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.masked_token = nn.Parameter(torch.zeros(1, 1, c.D))
        self.mem = nn.Parameter(torch.zeros(1, c.M, c.P))
        self.proj_q = nn.Linear(c.E, c.D)
        mk = lambda: DecoderBlock(c.P, c.pr_heads, c.pr_mlp, c.eps, c.rope_base)  # noqa: E731
        self.write_blocks = nn.ModuleList(mk() for _ in range(c.pr_write))
        self.read_blocks = nn.ModuleList(mk() for _ in range(c.pr_read))

    def inquire(self, g, mem):
        B, D = g.shape[0], self.proj_q.out_features
        x = torch.cat([self.proj_q(g)[:, None], self.masked_token.expand(B, 1, D)], -1)
        for b in self.read_blocks:
            x, _ = b(x, mem, None, None)
        return x[:, 0, D:]

    def update_mem(self, mem, g, pose_out):
        feat = torch.cat([self.proj_q(g), pose_out], -1)[:, None]
        for b in self.write_blocks:
            mem, _ = b(mem, feat, None, None)
        return mem


# ---- DPT -----------------------------------------------------------------------------------------------------------

class ResidualConvUnit(nn.Module):
    def __init__(self, f):
        super().__init__()
        self.conv1, self.conv2 = nn.Conv2d(f, f, 3, 1, 1), nn.Conv2d(f, f, 3, 1, 1)

    def forward(self, x):
        return self.conv2(F.relu(self.conv1(F.relu(x)))) + x


class FeatureFusionBlock(nn.Module):
    def __init__(self, f):
        super().__init__()
        self.resConfUnit1, self.resConfUnit2 = ResidualConvUnit(f), ResidualConvUnit(f)
        self.out_conv = nn.Conv2d(f, f, 1)

    def forward(self, x0, x1=None):
        out = x0 if x1 is None else x0 + self.resConfUnit1(x1)
        out = F.interpolate(self.resConfUnit2(out), scale_factor=2, mode="bilinear", align_corners=True)
        return self.out_conv(out)


class Scratch(nn.Module):
    def __init__(self, layer_dims, f):
        super().__init__()
        self.layer_rn = nn.ModuleList(nn.Conv2d(l, f, 3, 1, 1, bias=False) for l in layer_dims)
        # the checkpoints also hold layerN_rn: the same modules (storage-sharing state-dict entries)
        self.layer1_rn, self.layer2_rn, self.layer3_rn, self.layer4_rn = self.layer_rn
        for i in range(1, 5):
            setattr(self, f"refinenet{i}", FeatureFusionBlock(f))


class DPTHead(nn.Module):
    """DPTOutputAdapter: 4 token maps (encoder, two decoder hooks, last layer) -> [channels, H, W]."""

    def __init__(self, c, channels):
        super().__init__()
        ld, f = c.dpt_layers, c.dpt_F
        dims = [c.E, c.D, c.D, c.D]
        self.scratch = Scratch(ld, f)
        self.head = nn.Sequential(nn.Conv2d(f, f // 2, 3, 1, 1), nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
                                  nn.Conv2d(f // 2, c.dpt_last, 3, 1, 1), nn.ReLU(), nn.Conv2d(c.dpt_last, channels, 1))
        self.act_postprocess = nn.ModuleList([
            nn.Sequential(nn.Conv2d(dims[0], ld[0], 1), nn.ConvTranspose2d(ld[0], ld[0], 4, 4)),
            nn.Sequential(nn.Conv2d(dims[1], ld[1], 1), nn.ConvTranspose2d(ld[1], ld[1], 2, 2)),
            nn.Sequential(nn.Conv2d(dims[2], ld[2], 1)),
            nn.Sequential(nn.Conv2d(dims[3], ld[3], 1), nn.Conv2d(ld[3], ld[3], 3, 2, 1)),
        ])

    def forward(self, layers, gh, gw):
        rn = []
        for i, t in enumerate(layers):
            m = t.transpose(1, 2).reshape(t.shape[0], t.shape[2], gh, gw)
            rn.append(self.scratch.layer_rn[i](self.act_postprocess[i](m)))
        s = self.scratch
        p4 = s.refinenet4(rn[3])[:, :, :rn[2].shape[2], :rn[2].shape[3]]
        p3 = s.refinenet3(p4, rn[2])
        p2 = s.refinenet2(p3, rn[1])
        p1 = s.refinenet1(p2, rn[0])
        return self.head(p1)


class DownstreamHead(nn.Module):
    def __init__(self, c):
        super().__init__()
        D, p = c.D, c.patch
        self.c = c
        if c.head_type == "linear":
            self.proj = Mlp(D, c.lin_hidden, 4 * p * p)
            if c.rgb_head:
                self.rgb_proj = Mlp(D, c.lin_hidden, 3 * p * p)
        else:
            self.dpt_self = DPTHead(c, c.dpt_channels["dpt_self"])
        self.pose_head = nn.Module()
        self.pose_head.mlp = Mlp(D, c.pose_hidden, 7)
        self.final_transform = nn.ModuleList(
            ConditionModulationBlock(D, c.ft_heads, c.ft_mlp, c.eps, c.rope_base) for _ in range(c.ft_blocks))
        if c.head_type == "linear":
            self.cross_proj = Mlp(D, c.lin_hidden, 4 * p * p)
        else:
            self.dpt_cross = DPTHead(c, c.dpt_channels["dpt_cross"])
            if c.rgb_head:
                self.dpt_rgb = DPTHead(c, c.dpt_channels["dpt_rgb"])


def unpatchify(tok, gh, gw, ch, p):
    """[B, K, ch·p²] -> [B, ch, gh·p, gw·p] (pixel_shuffle: feature c·p² + dy·p + dx of patch (gy, gx))."""
    B = tok.shape[0]
    return tok.reshape(B, gh, gw, ch, p, p).permute(0, 3, 1, 4, 2, 5).reshape(B, ch, gh * p, gw * p)


def postprocess_pts_conf(m, pos_z, vmin, vmax):
    """map [B, 4, H, W] -> pts [B, H, W, 3] (exp depth: xyz/|xyz| · expm1|xyz|), conf [B, H, W] = vmin + min(e^x, vmax − vmin)."""
    xyz = m[:, :3]
    if pos_z:
        xyz = xyz * torch.sign(xyz[:, 2:3])
    d = xyz.norm(dim=1, keepdim=True)
    pts = xyz / d.clamp(min=1e-8) * torch.expm1(d)
    conf = vmin + torch.exp(m[:, 3]).clamp(max=vmax - vmin)
    return pts.permute(0, 2, 3, 1), conf


def postprocess_rgb(m):
    return ((torch.sigmoid(m) * (1 - 2e-6) + 1e-6 - 0.5) * 2).permute(0, 2, 3, 1)


def postprocess_pose(raw):
    """[B, 7] -> [tx, ty, tz, qw, qx, qy, qz] camera-to-world: t · expm1|t|/|t|, q/|q| with q_w >= 0."""
    t, q = raw[:, :3], raw[:, 3:]
    d = t.norm(dim=1, keepdim=True)
    t = t * (torch.expm1(d) / d.clamp(min=1e-8))
    q = q / q.norm(dim=1, keepdim=True).clamp(min=1e-12)
    q = torch.where(q[:, :1] < 0, -q, q)
    return torch.cat([t, q], 1)


def pose_to_matrix(pose):
    """[B, 7] (t, q_wxyz) -> [B, 4, 4] camera-to-world (pytorch3d quaternion_to_matrix, two_s = 2/|q|²)."""
    t, (w, x, y, z) = pose[:, :3], pose[:, 3:].unbind(1)
    s = 2.0 / (w * w + x * x + y * y + z * z)
    R = torch.stack([1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
                     s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w),
                     s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)], 1).reshape(-1, 3, 3)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=pose.dtype).expand(pose.shape[0], 1, 4)
    return torch.cat([torch.cat([R, t[:, :, None]], 2), bottom], 1)


# ---- the model -----------------------------------------------------------------------------------------------------

class CUT3R(nn.Module):
    """ARCroco3DStereo's parameters (state_dict names of the released checkpoints) and its recurrent forward."""

    def __init__(self, config):
        super().__init__()
        c = self.c = config if isinstance(config, Config) else Config(config)
        E, D, p = c.E, c.D, c.patch
        self.pose_token = nn.Parameter(torch.zeros(1, 1, D))
        self.masked_img_token = nn.Parameter(torch.zeros(1, E))
        self.masked_ray_map_token = nn.Parameter(torch.zeros(1, E))
        self.patch_embed = PatchEmbed(3, E, p)
        self.patch_embed_ray_map = PatchEmbed(6, E, p)  # the ray-map encoder (query), never run on images
        self.enc_blocks = nn.ModuleList(Block(E, c.enc_heads, c.mlp_ratio, c.eps, c.rope_base, c.enc_fp16)
                                        for _ in range(c.enc_depth))
        self.enc_norm = layer_norm(E, c.eps)
        self.decoder_embed = nn.Linear(E, D)
        self.dec_blocks = nn.ModuleList(DecoderBlock(D, c.dec_heads, c.mlp_ratio, c.eps, c.rope_base)
                                        for _ in range(c.dec_depth))
        self.dec_norm = layer_norm(D, c.eps)
        # upstream: Block(enc_embed_dim, 16, 4, qkv_bias=True, rope=self.rope) of src/dust3r/blocks.py, whose Attention
        # rotates q and k in float32 (q.float()); the image encoder's blocks are croco's (src/croco/models/blocks.py),
        # which round q and k to fp16 around RoPE. So the ray encoder has no fp16 rounding.
        self.enc_blocks_ray_map = nn.ModuleList(Block(E, max(c.ray_heads, 1), 4, c.eps, c.rope_base, False)
                                                for _ in range(c.ray_enc_depth))
        self.enc_norm_ray_map = layer_norm(E, c.eps)
        self.pose_retriever = PoseRetriever(c)
        self.register_tokens = nn.Embedding(c.N, E)
        self.decoder_embed_state = nn.Linear(E, D)
        self.dec_blocks_state = nn.ModuleList(DecoderBlock(D, c.state_heads, c.mlp_ratio, c.eps, c.rope_base)
                                              for _ in range(c.dec_depth))
        self.dec_norm_state = layer_norm(D, c.eps)
        self.downstream_head = DownstreamHead(c)
        self.register_buffer("state_pos", c.state_positions(), persistent=False)

    # -- loading and saving --
    @classmethod
    def from_folder(cls, folder):
        with open(os.path.join(folder, "config.json")) as f:
            cfg = json.load(f)
        model = cls(cfg.get("model", cfg))
        model.load_arrays(safetensors_np.read(os.path.join(folder, "weights.safetensors")))
        return model

    def load_arrays(self, arrays):
        """Loads {name: array}; every state-dict entry must be present with its shape (leading 1s tolerated)."""
        sd = self.state_dict()
        missing = [n for n in sd if n not in arrays]
        unknown = [n for n in arrays if n not in sd]
        if missing or unknown:
            raise KeyError(f"weights do not match the config: missing {missing[:3]} ({len(missing)}), "
                           f"unexpected {unknown[:3]} ({len(unknown)})")
        with torch.no_grad():
            for n, t in sd.items():
                a = torch.from_numpy(np.ascontiguousarray(arrays[n], dtype=np.float32))
                if a.numel() != t.numel() or a.squeeze().shape != t.squeeze().shape:
                    raise ValueError(f"tensor '{n}': shape {list(a.shape)}, the config expects {list(t.shape)}")
                t.copy_(a.reshape(t.shape))

    def constructor_string(self, img_hw):
        """ARCroco3DStereo(ARCroco3DStereoConfig(...)) as a checkpoint's args.model carries it."""
        c = self.c
        kw = dict(state_size=c.N, state_pe=c.state_pe, pos_embed=f"RoPE{c.rope_base:g}", rgb_head=c.rgb_head,
                  pose_head=True, patch_embed_cls="ManyAR_PatchEmbed", img_size=tuple(img_hw), head_type=c.head_type,
                  output_mode="pts3d+pose", depth_mode=("exp", -math.inf, math.inf),
                  conf_mode=("exp", c.conf_vmin, math.inf), pose_mode=("exp", -math.inf, math.inf),
                  enc_embed_dim=c.E, enc_depth=c.enc_depth, enc_num_heads=c.enc_heads, dec_embed_dim=c.D,
                  dec_depth=c.dec_depth, dec_num_heads=c.dec_heads, landscape_only=False,
                  state_dec_num_heads=c.state_heads, local_mem_size=c.M, ray_enc_depth=c.ray_enc_depth,
                  patch_size=c.patch)
        text = ", ".join(f"{k}={v!r}" for k, v in kw.items())
        return f"ARCroco3DStereo(ARCroco3DStereoConfig({text}))"

    def save_checkpoint(self, path, img_hw, extra=None):
        """torch.save in the released layout: {"model": state_dict, "args": {"model": constructor}, ...}."""
        obj = {"model": self.state_dict(), "args": {"model": self.constructor_string(img_hw)}}
        obj.update(extra or {})
        torch.save(obj, path)

    # -- initial state --
    def initial_state(self, batch):
        S = self.decoder_embed_state(self.register_tokens.weight)[None].expand(batch, -1, -1)
        return S, self.pose_retriever.mem.expand(batch, -1, -1)

    # -- one frame --
    def encode(self, img):
        return self._encode(img, self.patch_embed, self.enc_blocks, self.enc_norm, "image")

    def encode_ray_map(self, raymap):
        """raymap [B, 6, H, W] (ray_map()) -> feat [B, K, E], pos, grid: upstream src/dust3r/model.py
        ARCroco3DStereo._encode_ray_map (patch_embed_ray_map, enc_blocks_ray_map, enc_norm_ray_map)."""
        self.check_ray_heads()
        if raymap.dim() != 4 or raymap.shape[1] != 6:
            raise ValueError(f"ray map: expected [B, 6, H, W], got {list(raymap.shape)}")
        return self._encode(raymap, self.patch_embed_ray_map, self.enc_blocks_ray_map, self.enc_norm_ray_map, "ray map")

    def check_ray_heads(self):
        E, h = self.c.E, self.c.ray_heads
        if h <= 0 or E % h or (E // h) % 4:
            raise ValueError(f"ray_enc_num_heads {h} with enc_embed_dim {E}: expected a head count that divides it "
                             f"into head dims divisible by 4 (cuRoPE2D), got head dim {E / max(h, 1):g}; set "
                             f"model.ray_enc_num_heads in config.json")

    def _encode(self, x, embed, blocks, norm, what):
        c = self.c
        B, _, H, W = x.shape
        if H % c.patch or W % c.patch:
            raise ValueError(f"{what} {W}x{H} (WxH): expected multiples of the patch size {c.patch}")
        gh, gw = H // c.patch, W // c.patch
        yy, xx = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
        pos = torch.stack([yy.reshape(-1), xx.reshape(-1)], 1)
        x = embed(x)
        for b in blocks:
            x = b(x, pos)
        return norm(x), pos, (gh, gw)

    def query(self, raymap, state, mem):
        """The state's view of a camera: upstream src/dust3r/model.py ARCroco3DStereo.inference_step. raymap
        [B, 6, H, W] (ray_map()), state [B, N, D], mem [B, M, 2D]; pose_in = inquire(mean of the ray tokens, mem), the
        decoder against S, the heads (DPT layer 0 = the ray tokens). Writes nothing: returns the outputs with feat, g,
        pose_in, pose_out and the candidate Ŝ (state_new), which inference_step discards."""
        feat, pos, grid = self.encode_ray_map(raymap)
        g = feat.mean(1)
        pose_in = self.pose_retriever.inquire(g, mem)
        state_new, dec, hooks, _ = self.decode(state, feat, pos, pose_in, False)
        out = self.heads(feat, dec, hooks, pos, grid)
        out.update(feat=feat, pos=pos, g=g, pose_in=pose_in, pose_out=dec[:, 0], state_new=state_new)
        return out

    def decode(self, state, feat, pos, pose_in, want_logits):
        img = torch.cat([pose_in[:, None], self.decoder_embed(feat)], 1)
        ipos = torch.cat([torch.full((1, 2), -1, dtype=torch.int64), pos], 0)
        hooks, logits = [], []
        st = state
        for l in range(self.c.dec_depth):
            st_new, lg = self.dec_blocks_state[l](st, img, self.state_pos, ipos, want_logits)
            img, _ = self.dec_blocks[l](img, st, ipos, self.state_pos)
            st = st_new
            hooks.append(img[:, 1:])
            if want_logits:
                logits.append(lg)
        return self.dec_norm_state(st), self.dec_norm(img), hooks, logits

    def heads(self, feat, dec, hooks, pos, grid):
        c, h = self.c, self.downstream_head
        gh, gw = grid
        pose_out, tokens = dec[:, 0], dec[:, 1:]
        pose_raw = h.pose_head.mlp(pose_out)
        x = tokens
        for b in h.final_transform:
            x = b(x, pose_out, pos)
        out = {"pose_raw": pose_raw, "camera_pose": postprocess_pose(pose_raw), "cross_tokens": x}
        if c.head_type == "linear":
            p = c.patch
            raw_self = unpatchify(h.proj(tokens), gh, gw, 4, p)
            raw_cross = unpatchify(h.cross_proj(x), gh, gw, 4, p)
            raw_rgb = unpatchify(h.rgb_proj(tokens), gh, gw, 3, p) if c.rgb_head else None
            pos_z = True
        else:
            hk = [hooks[c.dpt_hooks[1] - 1], hooks[c.dpt_hooks[2] - 1]]
            raw_self = h.dpt_self([feat, hk[0], hk[1], tokens], gh, gw)
            raw_cross = h.dpt_cross([feat, hk[0], hk[1], x], gh, gw)
            raw_rgb = h.dpt_rgb([feat, hk[0], hk[1], tokens], gh, gw) if c.rgb_head else None
            pos_z = False
        out["pts3d_in_self_view"], out["conf_self"] = postprocess_pts_conf(raw_self, pos_z, c.conf_vmin, c.conf_vmax)
        out["pts3d_in_other_view"], out["conf"] = postprocess_pts_conf(raw_cross, False, c.conf_vmin, c.conf_vmax)
        if raw_rgb is not None:
            out["rgb"] = postprocess_rgb(raw_rgb)
        return out

    def step(self, img, state, mem, first, rule="cut3r", update=None):
        """One frame. img [B, 3, H, W] normalised to [-1, 1]; state [B, N, D]; mem [B, M, 2D]; first: no retrieved
        pose (frame 0 of a chunk: full write). update: [B] 0/1 or None (all 1). Returns (outputs, state', mem')."""
        feat, pos, grid = self.encode(img)
        g = feat.mean(1)
        B = img.shape[0]
        pose_in = self.pose_token[:, 0].expand(B, -1) if first else self.pose_retriever.inquire(g, mem)
        want = rule == "ttt3r" or not self.training
        state_new, dec, hooks, logits = self.decode(state, feat, pos, pose_in, want)
        pose_out = dec[:, 0]
        out = self.heads(feat, dec, hooks, pos, grid)
        mem_after = self.pose_retriever.update_mem(mem, g, pose_out)
        beta = torch.sigmoid(torch.stack(logits, 1).mean(dim=(1, 2, 4))) if want else None  # [B, N]
        u = torch.ones(B, dtype=img.dtype) if update is None else update.to(img.dtype)
        if rule == "cut3r" or first:
            gate = u[:, None].expand(B, self.c.N)
        elif rule == "ttt3r":
            gate = u[:, None] * beta
        else:
            raise ValueError(f"rule {rule!r}: this port implements cut3r and ttt3r")
        G = gate[:, :, None]
        state_after = state_new * G + state * (1 - G)
        mem_next = torch.where(u[:, None, None] > 0, mem_after, mem)
        out.update(feat=feat, pos=pos, g=g, pose_in=pose_in, pose_out=pose_out, state_new=state_new, gate=gate,
                   state_after=state_after, mem_after=mem_after)
        if beta is not None:
            out["beta"] = beta
            out["logits"] = logits  # per state-decoder layer [B, H, N, 1 + P], pose key first (for an external gate)
        return out, state_after, mem_next


def ray_map(c2w_rel, intrinsics, height, width):
    """[6, H, W] float32 ray map of a camera: upstream src/dust3r/datasets/base/base_multiview_dataset.py get_ray_map,
    in float64 as there. c2w_rel: camera-to-first-frame 4x4 (inv(c2w_first) @ c2w_view), intrinsics 3x3. Pixel (i, j)
    at integer coordinates; ro = t; rd = normalize((c2w_rel @ [K⁻¹ [i, j, 1]; 1])[:3]) = normalize(R K⁻¹ [i, j, 1] + t)
    (the homogeneous 1 carries the translation into the direction, as upstream does)."""
    c2w = np.asarray(c2w_rel, np.float64)
    K = np.asarray(intrinsics, np.float64)
    i, j = np.meshgrid(np.arange(width), np.arange(height), indexing="xy")
    grid = np.stack([i, j, np.ones_like(i)], -1).reshape(-1, 3).T
    rd = np.linalg.inv(K) @ grid
    rd = (c2w @ np.vstack([rd, np.ones_like(rd[0])])).T[:, :3].reshape(height, width, 3)
    rd = rd / np.linalg.norm(rd, axis=-1, keepdims=True)
    ro = np.broadcast_to(c2w[:3, 3], (height, width, 3))
    return np.concatenate([ro, rd], -1).astype(np.float32).transpose(2, 0, 1).copy()


OUT_NAMES = ("pts3d_in_self_view", "conf_self", "rgb", "camera_pose", "pts3d_in_other_view", "conf")
FRAME_NAMES = ("feat", "pos", "g", "pose_in", "pose_out", "state_new", "beta", "gate", "state_after", "mem_after",
               "pose_raw")


@torch.no_grad()
def trace(model, frames, rule="cut3r"):
    """The golden trace layout of a run over frames ([3, H, W] arrays in [-1, 1]): {"init.*", "frameTTT.<core name>"}
    as numpy arrays, batch dimension dropped (tests/data/README.md)."""
    was = model.training
    model.eval()
    S, mem = model.initial_state(1)
    out = {"init.state": S[0].numpy().copy(), "init.state_pos": model.state_pos.numpy().copy(),
           "init.mem": mem[0].numpy().copy()}
    for t, img in enumerate(frames):
        o, S, mem = model.step(torch.as_tensor(np.asarray(img, dtype=np.float32))[None], S, mem, t == 0, rule)
        for k in FRAME_NAMES:
            v = o[k] if k == "pos" else o[k][0]
            out[f"frame{t:03d}.{k}"] = v.numpy().copy()
        for k in OUT_NAMES:
            if k in o:
                out[f"frame{t:03d}.out.{k}"] = o[k][0].numpy().copy()
    model.train(was)
    return out
