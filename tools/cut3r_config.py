"""CUT3R model description: the checkpoint's constructor string + its tensor shapes -> the project's config.json.

Contract:
  parse_constructor(text) -> {keyword: value}: accepts exactly
      ARCroco3DStereo(ARCroco3DStereoConfig(key=literal, ...))
  where a literal is a number, string, bool, None, inf/nan (optionally negated), or a tuple/list/dict of literals;
  it evaluates nothing (an ast walk), and raises ConfigError on anything else.
  build_model_config(kwargs, shapes) -> the "model" section of config.json (same keys as ../shared/golden/*/config.json),
  where shapes = {tensor name: shape tuple} in state-dict order. Keywords the string omits take CUT3R's defaults
  (ARCroco3DStereoConfig, CrocoConfig); sizes the string cannot carry (head dims, DPT widths, linear-head widths,
  memory shape, block counts) are read from the shapes; every value the string does carry is checked against the
  shapes, and a mismatch raises ConfigError naming the keyword, the tensor and both values.
Facts of CUT3R's code used here (CUT3R/CUT3R @ 8bc15dc, TTT3R @ cc6142b): the ray-map encoder has 16 heads; the pose
retriever (LocalMemory) has 2 write and 2 read blocks of width 2*dec_embed_dim with dec_num_heads heads; the final
transform is 2 ConditionModulationBlocks with dec_num_heads heads; the pose head is Mlp(D -> 4D -> 7); LayerNorm eps
1e-6; the DPT adapters assume patch 16 and take hooks [0, L*2//4, L*3//4, L] of the decoder.
"""

import ast
import math
import re
import sys


class ConfigError(Exception):
    """The model description is unknown or contradicts the tensors; one-line message."""


# ARCroco3DStereoConfig and CrocoConfig keyword defaults (CUT3R src/dust3r/model.py, src/croco/models/croco.py).
DEFAULTS = {
    "output_mode": "pts3d",
    "head_type": "linear",
    "depth_mode": ("exp", -math.inf, math.inf),
    "conf_mode": ("exp", 1, math.inf),
    "pose_mode": ("exp", -math.inf, math.inf),
    "freeze": "none",
    "landscape_only": True,
    "patch_embed_cls": "PatchEmbedDust3R",
    "ray_enc_depth": 2,
    "state_size": 324,
    "local_mem_size": 256,
    "state_pe": "2d",
    "state_dec_num_heads": 16,
    "depth_head": False,
    "rgb_head": False,
    "pose_conf_head": False,
    "pose_head": False,
    "model_update_type": "cut3r",  # TTT3R's fork adds this keyword
    # CrocoConfig
    "img_size": 224,
    "patch_size": 16,
    "mask_ratio": 0.9,
    "enc_embed_dim": 768,
    "enc_depth": 12,
    "enc_num_heads": 12,
    "dec_embed_dim": 512,
    "dec_depth": 8,
    "dec_num_heads": 16,
    "mlp_ratio": 4,
    "norm_im2_in_dec": True,
    "pos_embed": "cosine",
}

RAY_ENC_NUM_HEADS = 16
POSE_RETRIEVER_DEPTH = 2
FINAL_TRANSFORM_BLOCKS = 2
DPT_PATCH = 16
REAL_DPT = {"feature_dim": 256, "last_dim": 128, "layer_dims": [96, 192, 384, 768]}

_CONSTRUCTOR = "ARCroco3DStereo(ARCroco3DStereoConfig(key=value, ...))"


def _short(text, n=90):
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[: n - 3] + "..."


def _literal(node, text):
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float, str, bool, type(None))):
        return node.value
    if isinstance(node, ast.Name) and node.id in ("inf", "nan", "True", "False", "None"):
        return {"inf": math.inf, "nan": math.nan, "True": True, "False": False, "None": None}[node.id]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _literal(node.operand, text)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"unknown model string: unary sign on a non-number in {_short(text)!r}")
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.Tuple):
        return tuple(_literal(e, text) for e in node.elts)
    if isinstance(node, ast.List):
        return [_literal(e, text) for e in node.elts]
    if isinstance(node, ast.Dict):
        if any(k is None for k in node.keys):
            raise ConfigError(f"unknown model string: '**' inside a dict in {_short(text)!r}")
        return {_literal(k, text): _literal(v, text) for k, v in zip(node.keys, node.values)}
    what = type(node).__name__
    if isinstance(node, ast.Name):
        what = f"name '{node.id}'"
    elif isinstance(node, ast.Call):
        what = "a call"
    raise ConfigError(f"unknown model string: {what} where a literal value was expected in {_short(text)!r}")


def parse_constructor(text):
    """The keyword arguments of ARCroco3DStereo(ARCroco3DStereoConfig(...)); evaluates nothing."""
    if not isinstance(text, str) or not text.strip():
        raise ConfigError("the checkpoint carries no model string (args.model); pass --model-string")
    if len(text) > 100000:
        raise ConfigError("unknown model string: longer than 100000 characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError) as e:
        raise ConfigError(f"unknown model string (not an expression: {getattr(e, 'msg', e)}): {_short(text)!r}") from None
    outer = tree.body

    def is_call(node, name):
        return isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == name

    if not is_call(outer, "ARCroco3DStereo"):
        name = outer.func.id if isinstance(outer, ast.Call) and isinstance(outer.func, ast.Name) else None
        got = f"model '{name}'" if name else _short(text)
        raise ConfigError(f"unknown model string: expected {_CONSTRUCTOR}, got {got!r}")
    if len(outer.args) != 1 or outer.keywords or not is_call(outer.args[0], "ARCroco3DStereoConfig"):
        raise ConfigError(f"unknown model string: expected {_CONSTRUCTOR}, got {_short(text)!r}")
    inner = outer.args[0]
    if inner.args:
        raise ConfigError(f"unknown model string: ARCroco3DStereoConfig takes keyword arguments only, got "
                          f"{_short(text)!r}")
    kwargs = {}
    for kw in inner.keywords:
        if kw.arg is None:
            raise ConfigError(f"unknown model string: '**' arguments are not supported in {_short(text)!r}")
        if kw.arg in kwargs:
            raise ConfigError(f"unknown model string: keyword '{kw.arg}' given twice")
        if kw.arg not in DEFAULTS:
            if kw.arg == "norm_layer":
                raise ConfigError("model string sets norm_layer; only CUT3R's LayerNorm(eps=1e-6) is supported")
            raise ConfigError(f"unknown model string: ARCroco3DStereoConfig has no keyword '{kw.arg}' "
                              f"(known: {', '.join(sorted(DEFAULTS))})")
        kwargs[kw.arg] = _literal(kw.value, text)
    return kwargs


# ---- from shapes ---------------------------------------------------------------------------------------------------


class _Shapes:
    def __init__(self, shapes):
        self.shapes = shapes

    def has(self, name):
        return name in self.shapes

    def get(self, name, why):
        s = self.shapes.get(name)
        if s is None:
            raise ConfigError(f"tensor '{name}' is missing from the state dict (needed for {why})")
        return tuple(s)

    def expect(self, name, shape, why):
        s = self.get(name, why)
        if tuple(s) != tuple(shape):
            raise ConfigError(f"tensor '{name}' has shape {list(s)}, expected {list(shape)} ({why})")
        return s

    def count(self, prefix):
        """Number of consecutive blocks prefix.0., prefix.1., ... present."""
        pat = re.compile(re.escape(prefix) + r"\.(\d+)\.")
        seen = set()
        for name in self.shapes:
            m = pat.match(name)
            if m:
                seen.add(int(m.group(1)))
        n = len(seen)
        if seen and seen != set(range(n)):
            raise ConfigError(f"blocks of '{prefix}' are not numbered 0..{n - 1}: {sorted(seen)[:8]}")
        return n


def _check(key, value, actual, tensor, shape):
    if value != actual:
        raise ConfigError(f"model string says {key}={value!r} but tensor '{tensor}' has shape {list(shape)} "
                          f"({key} {actual!r})")


def _mode_json(mode):
    if not isinstance(mode, (tuple, list)):
        return mode
    out = []
    for v in mode:
        if isinstance(v, float) and math.isinf(v):
            out.append("inf" if v > 0 else "-inf")
        elif isinstance(v, float) and math.isnan(v):
            out.append("nan")
        else:
            out.append(v)
    return out


def _int_if_integral(v):
    return int(v) if isinstance(v, float) and v.is_integer() else v


def _check_block(S, prefix, dim, mlp_hidden, cross, why):
    """A ViT Block (cross=False) or DecoderBlock (cross=True) of width dim."""
    S.expect(f"{prefix}.norm1.weight", (dim,), why)
    S.expect(f"{prefix}.attn.qkv.weight", (3 * dim, dim), why)
    S.expect(f"{prefix}.attn.proj.weight", (dim, dim), why)
    S.expect(f"{prefix}.mlp.fc1.weight", (mlp_hidden, dim), why)
    S.expect(f"{prefix}.mlp.fc2.weight", (dim, mlp_hidden), why)
    if cross:
        for p in ("projq", "projk", "projv", "proj"):
            S.expect(f"{prefix}.cross_attn.{p}.weight", (dim, dim), why)


def build_model_config(kwargs, shapes, warn=None):
    """The "model" section of config.json from the constructor keywords and the state-dict shapes. `warn(text)` is
    told what converts but cannot run (default: print to stderr)."""
    if warn is None:
        def warn(text):
            print(f"warning: {text}", file=sys.stderr)
    S = _Shapes(shapes)
    cfg = dict(DEFAULTS)
    cfg.update(kwargs)
    given = set(kwargs)

    def chk(key, actual, tensor):
        """Cross-check a keyword the string carries; take the tensor's value when the string omits it."""
        if key in given:
            _check(key, cfg[key], actual, tensor, S.get(tensor, key))
        return actual

    # -- supported variants --
    if not (isinstance(cfg["pos_embed"], str) and cfg["pos_embed"].startswith("RoPE")):
        raise ConfigError(f"pos_embed={cfg['pos_embed']!r} is not supported (CUT3R's checkpoints use RoPE100)")
    try:
        rope_base = float(cfg["pos_embed"][len("RoPE"):])
    except ValueError:
        raise ConfigError(f"pos_embed={cfg['pos_embed']!r}: expected RoPE<base>, e.g. RoPE100") from None
    if cfg["head_type"] not in ("linear", "dpt"):
        raise ConfigError(f"head_type={cfg['head_type']!r} is not supported (linear or dpt)")
    if cfg["output_mode"] != "pts3d+pose":
        raise ConfigError(f"output_mode={cfg['output_mode']!r} is not supported (CUT3R's recurrent models use "
                          "'pts3d+pose')")
    if not cfg["pose_head"]:
        raise ConfigError("pose_head=False is not supported: the recurrent model needs the pose token and retriever")
    if cfg["patch_embed_cls"] not in ("PatchEmbedDust3R", "ManyAR_PatchEmbed"):
        raise ConfigError(f"patch_embed_cls={cfg['patch_embed_cls']!r} is unknown (PatchEmbedDust3R or "
                          "ManyAR_PatchEmbed)")
    if cfg["state_pe"] not in ("2d", "1d", "none"):
        raise ConfigError(f"state_pe={cfg['state_pe']!r} is unknown (2d, 1d or none)")
    for key in ("depth_mode", "conf_mode", "pose_mode"):
        mode = cfg[key]
        if not (isinstance(mode, (tuple, list)) and len(mode) == 3 and mode[0] == "exp"):
            raise ConfigError(f"{key}={mode!r} is not supported (expected ('exp', vmin, vmax))")
    img = cfg["img_size"]
    img_size = [img, img] if isinstance(img, int) else list(img) if isinstance(img, (tuple, list)) else None
    if img_size is None or len(img_size) != 2 or not all(isinstance(v, int) and v > 0 for v in img_size):
        raise ConfigError(f"img_size={img!r}: expected an integer or a pair of positive integers")

    # -- encoder --
    pw = S.get("patch_embed.proj.weight", "patch embedding")
    if len(pw) != 4 or pw[1] != 3 or pw[2] != pw[3]:
        raise ConfigError(f"tensor 'patch_embed.proj.weight' has shape {list(pw)}, expected [E, 3, p, p]")
    enc_dim = chk("enc_embed_dim", pw[0], "patch_embed.proj.weight")
    patch = chk("patch_size", pw[2], "patch_embed.proj.weight")
    if img_size[0] % patch or img_size[1] % patch:
        raise ConfigError(f"img_size={img!r} is not a multiple of patch_size={patch}")
    S.expect("patch_embed_ray_map.proj.weight", (enc_dim, 6, patch, patch), "ray-map patch embedding")
    enc_depth = S.count("enc_blocks")
    if "enc_depth" in given and cfg["enc_depth"] != enc_depth:
        raise ConfigError(f"model string says enc_depth={cfg['enc_depth']} but the state dict has {enc_depth} "
                          "enc_blocks")
    if enc_depth == 0:
        raise ConfigError("the state dict has no enc_blocks.* tensors")
    fc1 = S.get("enc_blocks.0.mlp.fc1.weight", "encoder MLP")
    if fc1[0] % enc_dim:
        raise ConfigError(f"tensor 'enc_blocks.0.mlp.fc1.weight' has shape {list(fc1)}: hidden width is not a "
                          f"multiple of enc_embed_dim {enc_dim}")
    mlp_ratio = fc1[0] // enc_dim
    if "mlp_ratio" in given and float(cfg["mlp_ratio"]) != float(mlp_ratio):
        raise ConfigError(f"model string says mlp_ratio={cfg['mlp_ratio']} but tensor 'enc_blocks.0.mlp.fc1.weight' "
                          f"has shape {list(fc1)} (mlp_ratio {mlp_ratio})")
    for i in range(enc_depth):
        _check_block(S, f"enc_blocks.{i}", enc_dim, mlp_ratio * enc_dim, False, "encoder block")
    S.expect("enc_norm.weight", (enc_dim,), "encoder norm")

    def heads(key, width, what, rope=True):
        h = cfg[key]
        if not isinstance(h, int) or isinstance(h, bool) or h <= 0 or width % h:
            raise ConfigError(f"{key}={h!r} does not divide the {what} width {width}")
        if rope and (width // h) % 4:
            raise ConfigError(f"{key}={h}: head dim {width // h} of the {what} is not a multiple of 4 (RoPE2D)")
        return h

    enc_heads = heads("enc_num_heads", enc_dim, "encoder")

    # -- ray-map encoder (never run on images, but loaded) --
    ray_depth = S.count("enc_blocks_ray_map")
    if "ray_enc_depth" in given and cfg["ray_enc_depth"] != ray_depth:
        raise ConfigError(f"model string says ray_enc_depth={cfg['ray_enc_depth']} but the state dict has "
                          f"{ray_depth} enc_blocks_ray_map")
    for i in range(ray_depth):
        _check_block(S, f"enc_blocks_ray_map.{i}", enc_dim, 4 * enc_dim, False, "ray-map encoder block")
    S.expect("enc_norm_ray_map.weight", (enc_dim,), "ray-map encoder norm")
    if enc_dim % RAY_ENC_NUM_HEADS:
        # PyTorch builds, runs (on images), saves and loads this model: its ray-map encoder only fails when called
        warn(f"enc_embed_dim {enc_dim} is not a multiple of the ray-map encoder's {RAY_ENC_NUM_HEADS} heads: the "
             "model converts and runs on images, but its ray-map encoder cannot run (afg never calls it)")

    # -- decoder (image stream and state stream) --
    de = S.get("decoder_embed.weight", "decoder embedding")
    if len(de) != 2 or de[1] != enc_dim:
        raise ConfigError(f"tensor 'decoder_embed.weight' has shape {list(de)}, expected [D, {enc_dim}]")
    dec_dim = chk("dec_embed_dim", de[0], "decoder_embed.weight")
    dec_depth = S.count("dec_blocks")
    if "dec_depth" in given and cfg["dec_depth"] != dec_depth:
        raise ConfigError(f"model string says dec_depth={cfg['dec_depth']} but the state dict has {dec_depth} "
                          "dec_blocks")
    if dec_depth == 0:
        raise ConfigError("the state dict has no dec_blocks.* tensors")
    state_depth = S.count("dec_blocks_state")
    if state_depth != dec_depth:
        raise ConfigError(f"the state dict has {dec_depth} dec_blocks but {state_depth} dec_blocks_state")
    S.expect("decoder_embed_state.weight", (dec_dim, enc_dim), "state decoder embedding")
    norm_y = S.has("dec_blocks.0.norm_y.weight")
    if "norm_im2_in_dec" in given and bool(cfg["norm_im2_in_dec"]) != norm_y:
        raise ConfigError(f"model string says norm_im2_in_dec={cfg['norm_im2_in_dec']} but tensor "
                          f"'dec_blocks.0.norm_y.weight' is {'present' if norm_y else 'absent'}")
    for stream in ("dec_blocks", "dec_blocks_state"):
        for i in range(dec_depth):
            _check_block(S, f"{stream}.{i}", dec_dim, mlp_ratio * dec_dim, True, "decoder block")
            if norm_y:
                S.expect(f"{stream}.{i}.norm_y.weight", (dec_dim,), "decoder memory norm")
    S.expect("dec_norm.weight", (dec_dim,), "decoder norm")
    S.expect("dec_norm_state.weight", (dec_dim,), "state decoder norm")
    dec_heads = heads("dec_num_heads", dec_dim, "decoder")
    state_heads = heads("state_dec_num_heads", dec_dim, "state decoder")

    # -- state --
    rt = S.get("register_tokens.weight", "state tokens")
    if len(rt) != 2 or rt[1] != enc_dim:
        raise ConfigError(f"tensor 'register_tokens.weight' has shape {list(rt)}, expected [N, {enc_dim}]")
    state_size = chk("state_size", rt[0], "register_tokens.weight")
    grid_width = None
    if cfg["state_pe"] == "2d":
        grid_width = int(state_size ** 0.5)
        if grid_width % 2 == 1:
            grid_width += 1

    # -- pose token and retriever --
    S.expect("pose_token", (1, 1, dec_dim), "pose token")
    mem = S.get("pose_retriever.mem", "pose retriever memory")
    if len(mem) != 3 or mem[0] != 1 or mem[2] != 2 * dec_dim:
        raise ConfigError(f"tensor 'pose_retriever.mem' has shape {list(mem)}, expected [1, M, {2 * dec_dim}]")
    mem_size = chk("local_mem_size", mem[1], "pose_retriever.mem")
    S.expect("pose_retriever.proj_q.weight", (dec_dim, enc_dim), "pose retriever query projection")
    S.expect("pose_retriever.masked_token", (1, 1, dec_dim), "pose retriever masked token")
    write_blocks = S.count("pose_retriever.write_blocks")
    read_blocks = S.count("pose_retriever.read_blocks")
    if write_blocks != POSE_RETRIEVER_DEPTH or read_blocks != POSE_RETRIEVER_DEPTH:
        raise ConfigError(f"pose retriever has {write_blocks} write and {read_blocks} read blocks, CUT3R has "
                          f"{POSE_RETRIEVER_DEPTH} each")
    for kind in ("write_blocks", "read_blocks"):
        for i in range(POSE_RETRIEVER_DEPTH):
            _check_block(S, f"pose_retriever.{kind}.{i}", 2 * dec_dim, 4 * 2 * dec_dim, True, "pose retriever block")
    if (2 * dec_dim) % dec_heads:
        raise ConfigError(f"dec_num_heads={dec_heads} does not divide the pose retriever width {2 * dec_dim}")

    # -- heads --
    has_conf = bool(cfg["conf_mode"])
    pts_channels = 3 + int(has_conf)
    H = "downstream_head"
    n_ft = S.count(f"{H}.final_transform")
    if n_ft != FINAL_TRANSFORM_BLOCKS:
        raise ConfigError(f"the head has {n_ft} final_transform blocks, CUT3R has {FINAL_TRANSFORM_BLOCKS}")
    for i in range(n_ft):
        p = f"{H}.final_transform.{i}"
        S.expect(f"{p}.norm1.norm.weight", (dec_dim,), "final transform")
        S.expect(f"{p}.norm1.mlp.1.weight", (2 * dec_dim, dec_dim), "final transform modulation")
        S.expect(f"{p}.attn.qkv.weight", (3 * dec_dim, dec_dim), "final transform attention")
        S.expect(f"{p}.mlp.fc1.weight", (4 * dec_dim, dec_dim), "final transform MLP")
    ph1 = S.get(f"{H}.pose_head.mlp.fc1.weight", "pose head")
    ph2 = S.get(f"{H}.pose_head.mlp.fc2.weight", "pose head")
    if ph1[1:] != (dec_dim,) or len(ph2) != 2 or ph2[1] != ph1[0]:
        raise ConfigError(f"pose head MLP shapes {list(ph1)} / {list(ph2)} do not chain from width {dec_dim}")
    if ph2[0] != 7:
        raise ConfigError(f"pose head outputs {ph2[0]} values, expected 7 (absT_quaR)")

    head_type = cfg["head_type"]
    has_linear = S.has(f"{H}.proj.fc1.weight")
    has_dpt = S.has(f"{H}.dpt_self.head.0.weight")
    actual_head = "dpt" if has_dpt and not has_linear else "linear" if has_linear and not has_dpt else None
    if actual_head is None:
        raise ConfigError("the state dict holds neither exactly a linear head (downstream_head.proj.*) nor a DPT "
                          "head (downstream_head.dpt_self.*)")
    if head_type != actual_head:
        raise ConfigError(f"model string says head_type={head_type!r} but the state dict holds a {actual_head} head")

    rgb = bool(cfg["rgb_head"])
    rgb_present = S.has(f"{H}.rgb_proj.fc1.weight") or S.has(f"{H}.dpt_rgb.head.0.weight")
    if rgb != rgb_present:
        raise ConfigError(f"model string says rgb_head={cfg['rgb_head']} but the RGB head tensors are "
                          f"{'present' if rgb_present else 'absent'}")

    model = {
        "enc_embed_dim": enc_dim,
        "enc_depth": enc_depth,
        "enc_num_heads": enc_heads,
        "enc_head_dim": enc_dim // enc_heads,
        "dec_embed_dim": dec_dim,
        "dec_depth": dec_depth,
        "dec_num_heads": dec_heads,
        "dec_head_dim": dec_dim // dec_heads,
        "state_dec_num_heads": state_heads,
        "state_head_dim": dec_dim // state_heads,
        "state_size": state_size,
        "state_pe": cfg["state_pe"],
        "state_pos_grid_width": grid_width,
        "local_mem_size": mem_size,
        "ray_enc_depth": ray_depth,
        "ray_enc_num_heads": RAY_ENC_NUM_HEADS,
        "patch_size": patch,
        "patch_embed_cls": cfg["patch_embed_cls"],
        "img_size_ctor": img_size,
        "pos_embed": cfg["pos_embed"],
        "rope": {
            "base": rope_base,
            "F0": 1.0,
            "semantics": "cuRoPE2D CUDA kernel (negative positions allowed)",
            "pose_token_pos": [-1, -1],
        },
        "encoder_qk_fp16_around_rope": True,
        "mlp_ratio": _int_if_integral(mlp_ratio),
        "mlp_act": "GELU (exact, erf)",
        "layernorm_eps": 1e-06,
        "layernorm_affine": True,
        "n_layernorms": 0,
        "qkv_bias": S.has("enc_blocks.0.attn.qkv.bias"),
        "all_linear_have_bias": True,
        "norm_im2_in_dec": norm_y,
        "pose_retriever": {
            "dim": 2 * dec_dim,
            "num_heads": dec_heads,
            "head_dim": 2 * dec_dim // dec_heads,
            "write_blocks": write_blocks,
            "read_blocks": read_blocks,
            "mlp_ratio": 4,
            "rope": None,
            "proj_q": [enc_dim, dec_dim],
            "masked_token_dim": dec_dim,
            "mem_shape": [mem_size, 2 * dec_dim],
        },
        "head_type": head_type,
        "output_mode": cfg["output_mode"],
        "depth_mode": _mode_json(cfg["depth_mode"]),
        "conf_mode": _mode_json(cfg["conf_mode"]),
        "pose_mode": _mode_json(cfg["pose_mode"]),
        "landscape_only": bool(cfg["landscape_only"]),
        "rgb_head": rgb,
        "pose_head": bool(cfg["pose_head"]),
        "depth_head": bool(cfg["depth_head"]),
        "pose_conf_head": bool(cfg["pose_conf_head"]),
        "final_transform": {
            "blocks": n_ft,
            "type": "ConditionModulationBlock",
            "num_heads": dec_heads,
            "mlp_ratio": 4,
            "norm": "ModLN(LayerNorm eps 1e-6, SiLU+Linear(D,2D) -> shift,scale)",
            "rope": "image positions (no pose token)",
        },
        "pose_head_mlp": {"in": dec_dim, "hidden": ph1[0], "out": ph2[0], "act": "GELU"},
        "pose_encoding": "absT_quaR: [tx,ty,tz,qw,qx,qy,qz], camera-to-world",
    }

    # LayerNorms: every 1-D '<...norm...>.weight' (norm1/2/3, norm_y, enc_norm, dec_norm, ..., ModLN's inner norm).
    norms = [n for n, s in shapes.items() if len(s) == 1 and n.endswith(".weight")
             and "norm" in n.rsplit(".", 2)[-2]]
    for n in norms:
        b = n[: -len("weight")] + "bias"
        if not S.has(b):
            model["layernorm_affine"] = False
    model["n_layernorms"] = len(norms)
    # Linear layers: every 2-D '.weight' but the register-token embedding must have a bias.
    for n, s in shapes.items():
        if len(s) == 2 and n.endswith(".weight") and n != "register_tokens.weight":
            if not S.has(n[: -len("weight")] + "bias"):
                model["all_linear_have_bias"] = False

    if head_type == "linear":
        p2 = patch * patch
        w1 = S.get(f"{H}.proj.fc1.weight", "linear head")
        if w1[1:] != (dec_dim,):
            raise ConfigError(f"tensor '{H}.proj.fc1.weight' has shape {list(w1)}, expected [hidden, {dec_dim}]")
        hidden = w1[0]
        out = {"proj": pts_channels * p2, "cross_proj": pts_channels * p2}
        if rgb:
            out["rgb_proj"] = 3 * p2
        for name, width in out.items():
            S.expect(f"{H}.{name}.fc1.weight", (hidden, dec_dim), f"linear head {name}")
            S.expect(f"{H}.{name}.fc2.weight", (width, hidden),
                     f"linear head {name}: {width // p2} channels x patch {patch}^2")
        model["linear_head"] = {"mlp_hidden": hidden, "proj_out": out["proj"], "rgb_out": out.get("rgb_proj", 0),
                                "cross_proj_out": out["cross_proj"]}
    else:
        if patch != DPT_PATCH:
            raise ConfigError(f"patch_size={patch} with the DPT head: CUT3R's DPT adapter assumes patch {DPT_PATCH}")
        dim_tokens = [enc_dim, dec_dim, dec_dim, dec_dim]
        widths = None
        channels = {}
        adapters = ["dpt_self", "dpt_cross"] + (["dpt_rgb"] if rgb else [])
        for a in adapters:
            p = f"{H}.{a}"
            layer_dims = []
            for i in range(4):
                w = S.get(f"{p}.act_postprocess.{i}.0.weight", f"DPT {a} adapter {i}")
                if len(w) != 4 or w[1] != dim_tokens[i] or w[2:] != (1, 1):
                    raise ConfigError(f"tensor '{p}.act_postprocess.{i}.0.weight' has shape {list(w)}, expected "
                                      f"[C, {dim_tokens[i]}, 1, 1]")
                layer_dims.append(w[0])
            S.expect(f"{p}.act_postprocess.0.1.weight", (layer_dims[0], layer_dims[0], 4, 4), f"DPT {a} upsampling")
            S.expect(f"{p}.act_postprocess.1.1.weight", (layer_dims[1], layer_dims[1], 2, 2), f"DPT {a} upsampling")
            S.expect(f"{p}.act_postprocess.3.1.weight", (layer_dims[3], layer_dims[3], 3, 3), f"DPT {a} downsampling")
            fw = S.get(f"{p}.scratch.layer_rn.0.weight", f"DPT {a} layer_rn")
            feature_dim = fw[0]
            for i in range(4):
                S.expect(f"{p}.scratch.layer_rn.{i}.weight", (feature_dim, layer_dims[i], 3, 3), f"DPT {a} layer_rn")
                S.expect(f"{p}.scratch.layer{i + 1}_rn.weight", (feature_dim, layer_dims[i], 3, 3),
                         f"DPT {a} layer{i + 1}_rn (duplicate of layer_rn.{i})")
                r = f"{p}.scratch.refinenet{i + 1}"
                S.expect(f"{r}.out_conv.weight", (feature_dim, feature_dim, 1, 1), f"DPT {a} fusion block")
                for u in ("resConfUnit1", "resConfUnit2"):
                    for c in ("conv1", "conv2"):
                        S.expect(f"{r}.{u}.{c}.weight", (feature_dim, feature_dim, 3, 3), f"DPT {a} residual unit")
            if feature_dim % 2:
                raise ConfigError(f"DPT {a} feature_dim {feature_dim} is odd")
            S.expect(f"{p}.head.0.weight", (feature_dim // 2, feature_dim, 3, 3), f"DPT {a} head conv 0")
            h2 = S.get(f"{p}.head.2.weight", f"DPT {a} head conv 2")
            if len(h2) != 4 or h2[1] != feature_dim // 2 or h2[2:] != (3, 3):
                raise ConfigError(f"tensor '{p}.head.2.weight' has shape {list(h2)}, expected "
                                  f"[last_dim, {feature_dim // 2}, 3, 3]")
            last_dim = h2[0]
            h4 = S.get(f"{p}.head.4.weight", f"DPT {a} head conv 4")
            if len(h4) != 4 or h4[1] != last_dim or h4[2:] != (1, 1):
                raise ConfigError(f"tensor '{p}.head.4.weight' has shape {list(h4)}, expected [C, {last_dim}, 1, 1]")
            expected_channels = 3 if a == "dpt_rgb" else pts_channels
            if h4[0] != expected_channels:
                raise ConfigError(f"tensor '{p}.head.4.weight' has {h4[0]} output channels, expected "
                                  f"{expected_channels}")
            channels[a] = h4[0]
            w = {"feature_dim": feature_dim, "last_dim": last_dim, "layer_dims": layer_dims}
            if widths is None:
                widths = w
            elif widths != w:
                raise ConfigError(f"DPT adapters have different widths: {widths} vs {a} {w}")
        same = widths == REAL_DPT
        model["dpt_head"] = {
            "feature_dim": widths["feature_dim"],
            "last_dim": widths["last_dim"],
            "layer_dims": widths["layer_dims"],
            "REAL_MODEL_VALUES": dict(REAL_DPT, layer_dims=list(REAL_DPT["layer_dims"])),
            "note": ("widths as hard-coded in CUT3R (read from the tensor shapes)" if same else
                     "widths differ from CUT3R's hard-coded ones (read from the tensor shapes); structure unchanged"),
            "hooks": [0, dec_depth * 2 // 4, dec_depth * 3 // 4, dec_depth],
            "dim_tokens": dim_tokens,
            "patch_size_assumed": DPT_PATCH,
            "num_channels": channels,
            "head_type": "regression",
            "output_width_ratio": 1,
            "use_bn": any(".bn" in n or "batchnorm" in n.lower() for n in shapes if n.startswith(H + ".dpt")),
        }
    return model


KNOWN_PREFIXES = ("pose_token", "masked_img_token", "masked_ray_map_token", "patch_embed.", "patch_embed_ray_map.",
                  "enc_blocks.", "enc_norm.", "decoder_embed.", "dec_blocks.", "dec_norm.", "enc_blocks_ray_map.",
                  "enc_norm_ray_map.", "pose_retriever.", "register_tokens.", "decoder_embed_state.",
                  "dec_blocks_state.", "dec_norm_state.", "downstream_head.")


def unknown_tensors(names):
    return [n for n in names if not any(n == p or n.startswith(p) for p in KNOWN_PREFIXES)]


def parameter_groups(shapes, unique_names):
    """Parameter counts per module (shared entries once), in the order of the paper's breakdown."""
    groups = [
        ("encoder", ("patch_embed.", "enc_blocks.", "enc_norm.", "masked_img_token")),
        ("ray_map_encoder", ("patch_embed_ray_map.", "enc_blocks_ray_map.", "enc_norm_ray_map.",
                             "masked_ray_map_token")),
        ("decoder_state_stream", ("register_tokens.", "decoder_embed_state.", "dec_blocks_state.", "dec_norm_state.")),
        ("decoder_image_stream", ("decoder_embed.", "dec_blocks.", "dec_norm.", "pose_token")),
        ("pose_retriever", ("pose_retriever.",)),
        ("head_self", ("downstream_head.dpt_self.", "downstream_head.proj.")),
        ("head_cross", ("downstream_head.dpt_cross.", "downstream_head.cross_proj.")),
        ("head_rgb", ("downstream_head.dpt_rgb.", "downstream_head.rgb_proj.")),
        ("final_transform", ("downstream_head.final_transform.",)),
        ("pose_head", ("downstream_head.pose_head.",)),
    ]
    counts = {g: 0 for g, _ in groups}
    counts["other"] = 0
    for n in unique_names:
        numel = 1
        for d in shapes[n]:
            numel *= d
        for g, prefixes in groups:
            if any(n == p or n.startswith(p) for p in prefixes):
                counts[g] += numel
                break
        else:
            counts["other"] += numel
    if not counts["other"]:
        del counts["other"]
    return counts
