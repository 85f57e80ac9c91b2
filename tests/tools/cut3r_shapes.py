"""State-dict names and shapes of CUT3R's ARCroco3DStereo for given sizes, in the module order of the PyTorch model.

A test helper: checked against the golden weights (exact names, order and shapes) and against the parameter count of
CUT3R-512 measured in tests/data/golden_perf.md, it lets the tests build the real models' configs from shapes alone.
"""


def _linear(p, n_in, n_out):
    return [(p + ".weight", (n_out, n_in)), (p + ".bias", (n_out,))]


def _norm(p, d):
    return [(p + ".weight", (d,)), (p + ".bias", (d,))]


def _mlp(p, d, hidden, out):
    return _linear(p + ".fc1", d, hidden) + _linear(p + ".fc2", hidden, out)


def _block(p, d, ratio=4):
    return (_norm(p + ".norm1", d) + _linear(p + ".attn.qkv", d, 3 * d) + _linear(p + ".attn.proj", d, d)
            + _norm(p + ".norm2", d) + _mlp(p + ".mlp", d, ratio * d, d))


def _dec_block(p, d, ratio=4):
    out = _norm(p + ".norm1", d) + _linear(p + ".attn.qkv", d, 3 * d) + _linear(p + ".attn.proj", d, d)
    for q in ("projq", "projk", "projv", "proj"):
        out += _linear(p + ".cross_attn." + q, d, d)
    return out + _norm(p + ".norm2", d) + _norm(p + ".norm3", d) + _mlp(p + ".mlp", d, ratio * d, d) + _norm(
        p + ".norm_y", d)


def _conv(p, cin, cout, k, bias=True):
    out = [(p + ".weight", (cout, cin, k, k))]
    return out + [(p + ".bias", (cout,))] if bias else out


def _dpt(p, E, D, feature, last, dims, channels):
    out = []
    for i in range(4):
        out += _conv(f"{p}.scratch.layer{i + 1}_rn", dims[i], feature, 3, bias=False)
    for i in range(4):
        out += _conv(f"{p}.scratch.layer_rn.{i}", dims[i], feature, 3, bias=False)
    for i in range(4):
        r = f"{p}.scratch.refinenet{i + 1}"
        out += _conv(r + ".out_conv", feature, feature, 1)
        for u in ("resConfUnit1", "resConfUnit2"):
            out += _conv(f"{r}.{u}.conv1", feature, feature, 3) + _conv(f"{r}.{u}.conv2", feature, feature, 3)
    out += _conv(p + ".head.0", feature, feature // 2, 3) + _conv(p + ".head.2", feature // 2, last, 3)
    out += _conv(p + ".head.4", last, channels, 1)
    tokens = [E, D, D, D]
    out += _conv(f"{p}.act_postprocess.0.0", tokens[0], dims[0], 1) + _conv(f"{p}.act_postprocess.0.1", dims[0],
                                                                             dims[0], 4)
    out += _conv(f"{p}.act_postprocess.1.0", tokens[1], dims[1], 1) + _conv(f"{p}.act_postprocess.1.1", dims[1],
                                                                             dims[1], 2)
    out += _conv(f"{p}.act_postprocess.2.0", tokens[2], dims[2], 1)
    out += _conv(f"{p}.act_postprocess.3.0", tokens[3], dims[3], 1) + _conv(f"{p}.act_postprocess.3.1", dims[3],
                                                                             dims[3], 3)
    return out


def _final_transform(p, D):
    out = []
    for i in range(2):
        b = f"{p}.{i}"
        out += _norm(b + ".norm1.norm", D) + _linear(b + ".norm1.mlp.1", D, 2 * D)
        out += _linear(b + ".attn.qkv", D, 3 * D) + _linear(b + ".attn.proj", D, D)
        out += _norm(b + ".norm2.norm", D) + _linear(b + ".norm2.mlp.1", D, 2 * D)
        out += _mlp(b + ".mlp", D, 4 * D, D)
    return out


def cut3r_shapes(E, Le, D, L, N, M, p, head, rgb=True, ray_depth=2, dpt=(256, 128, (96, 192, 384, 768))):
    """[(name, shape)] of ARCroco3DStereo(enc E/Le, dec D/L, state N, memory M, patch p, head 'linear'|'dpt')."""
    out = [("pose_token", (1, 1, D)), ("masked_img_token", (1, E)), ("masked_ray_map_token", (1, E))]
    out += _conv("patch_embed.proj", 3, E, p) + _conv("patch_embed_ray_map.proj", 6, E, p)
    for i in range(Le):
        out += _block(f"enc_blocks.{i}", E)
    out += _norm("enc_norm", E) + _linear("decoder_embed", E, D)
    for i in range(L):
        out += _dec_block(f"dec_blocks.{i}", D)
    out += _norm("dec_norm", D)
    for i in range(ray_depth):
        out += _block(f"enc_blocks_ray_map.{i}", E)
    out += _norm("enc_norm_ray_map", E)
    out += [("pose_retriever.masked_token", (1, 1, D)), ("pose_retriever.mem", (1, M, 2 * D))]
    out += _linear("pose_retriever.proj_q", E, D)
    for kind in ("write_blocks", "read_blocks"):
        for i in range(2):
            out += _dec_block(f"pose_retriever.{kind}.{i}", 2 * D)
    out += [("register_tokens.weight", (N, E))] + _linear("decoder_embed_state", E, D)
    for i in range(L):
        out += _dec_block(f"dec_blocks_state.{i}", D)
    out += _norm("dec_norm_state", D)
    h = "downstream_head"
    pose = _mlp(h + ".pose_head.mlp", D, 4 * D, 7)
    if head == "linear":
        out += _mlp(h + ".proj", D, 4 * D, 4 * p * p)
        if rgb:
            out += _mlp(h + ".rgb_proj", D, 4 * D, 3 * p * p)
        out += pose + _final_transform(h + ".final_transform", D) + _mlp(h + ".cross_proj", D, 4 * D, 4 * p * p)
    else:
        feature, last, dims = dpt
        out += _dpt(h + ".dpt_self", E, D, feature, last, dims, 4) + _final_transform(h + ".final_transform", D)
        out += _dpt(h + ".dpt_cross", E, D, feature, last, dims, 4)
        if rgb:
            out += _dpt(h + ".dpt_rgb", E, D, feature, last, dims, 3)
        out += pose
    return out


def numel(shape):
    n = 1
    for d in shape:
        n *= d
    return n


def unique_parameters(entries):
    """Parameter count with the DPT duplicates layerN_rn (== layer_rn.(N-1)) counted once."""
    return sum(numel(s) for n, s in entries if not (".scratch.layer" in n and "_rn.weight" in n
                                                   and ".layer_rn." not in n))
