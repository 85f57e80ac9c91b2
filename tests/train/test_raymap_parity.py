"""The PyTorch port's ray-map query path (train/cut3r_torch.py: ray_map, CUT3R.encode_ray_map, CUT3R.query) against the
golden traces of the upstream code (tests/data/golden_raymap_*, made by tests/data/make_golden_raymap.py): every tensor of
every frame and query within max|a - b| <= 1e-4 * max(1, max|b|), both heads."""

import json
import os

import numpy as np
import pytest

from test_torch_parity import BOUND, DATA, compare, cut3r_torch, safetensors_np, torch  # the same bound and report

SETS = ("golden_raymap_linear", "golden_raymap_dpt")
OUTS = ("pts3d_in_self_view", "conf_self", "rgb", "camera_pose", "pts3d_in_other_view", "conf")


def load(golden):
    folder = os.path.join(DATA, golden)
    return (cut3r_torch.CUT3R.from_folder(folder), safetensors_np.read(os.path.join(folder, "inputs.safetensors")),
            safetensors_np.read(os.path.join(folder, "trace.safetensors")))


def run(model, inputs):
    """The golden sequence: the image frames through step (cut3r), each query on the state after its frame."""
    out = {}
    frames = sorted(k for k in inputs if k.endswith(".img"))
    queries = sorted({k.split(".")[0] for k in inputs if k.startswith("query")})
    S, mem = model.initial_state(1)
    out["init.state"], out["init.mem"] = S[0].numpy().copy(), mem[0].numpy().copy()
    out["init.state_pos"] = model.state_pos.numpy().copy()
    for t, f in enumerate(frames):
        out[f"frame{t:03d}.state_before"] = S[0].numpy().copy()
        o, S, mem = model.step(torch.from_numpy(inputs[f])[None], S, mem, t == 0)
        out[f"frame{t:03d}.state_after"] = S[0].numpy().copy()
        out[f"frame{t:03d}.mem_after"] = mem[0].numpy().copy()
        for k in OUTS:
            out[f"frame{t:03d}.out.{k}"] = o[k][0].numpy().copy()
        for q in queries:
            if int(inputs[f"{q}.after_frame"][0]) != t:
                continue
            S0, m0 = S.clone(), mem.clone()
            r = model.query(torch.from_numpy(inputs[f"{q}.ray_map"])[None], S, mem)
            assert torch.equal(S, S0) and torch.equal(mem, m0), "query wrote the state or the memory"
            out[f"{q}.ray_feat"] = r["feat"][0].numpy().copy()
            for k in ("g", "pose_in", "pose_out", "state_new") + OUTS:
                out[f"{q}.{k}" if k not in OUTS else f"{q}.out.{k}"] = r[k][0].numpy().copy()
    return out


@pytest.mark.parametrize("golden", SETS)
@torch.no_grad()
def test_query_parity(golden):
    torch.set_num_threads(1)
    model, inputs, gold = load(golden)
    model.eval()
    mine = run(model, inputs)
    failures, worst, compared = compare(mine, gold, lambda name: True)
    print(f"\n{golden}: {compared} tensors; worst max|a-b|/max(1,max|b|): " +
          " ".join(f"{k}={v:.2e}" for k, v in sorted(worst.items())))
    assert sum(1 for k in gold if k.startswith("query")) >= 70
    assert not failures, "; ".join(failures[:5])


@pytest.mark.parametrize("golden", SETS)
def test_ray_map_matches_upstream(golden):
    """ray_map(c2w, K, H, W) reproduces the ray maps upstream's get_ray_map made for the traces."""
    _, inputs, _ = load(golden)
    cfg = json.load(open(os.path.join(DATA, golden, "config.json")))["inputs"]
    n = 0
    for k in inputs:
        if k.endswith(".camera_to_first"):
            q = k.split(".")[0]
            got = cut3r_torch.ray_map(inputs[k], inputs["camera.intrinsics"], cfg["H"], cfg["W"])
            ref = inputs[f"{q}.ray_map"]
            assert got.shape == ref.shape
            assert np.abs(got - ref).max() <= 1e-6, f"{q}: max|diff| {np.abs(got - ref).max():.3g}"
            n += 1
    assert n >= 5


@torch.no_grad()
def test_ray_encoder_rotates_in_float32():
    """Upstream's ray encoder is src/dust3r/blocks.py's Block, whose attention rotates q and k in float32 (the image
    encoder's croco Block rounds them to fp16): the port's float32 ray encoder matches the traces, and the image
    encoder's fp16 rounding, planted in it, moves the ray tokens far beyond float32 noise."""
    model, inputs, gold = load("golden_raymap_linear")
    model.eval()
    rm = torch.from_numpy(inputs["query000.ray_map"])[None]
    ref = gold["query000.ray_feat"]
    err_fp32 = np.abs(model.encode_ray_map(rm)[0][0].numpy() - ref).max()
    for b in model.enc_blocks_ray_map:
        b.attn.fp16 = True
    err_fp16 = np.abs(model.encode_ray_map(rm)[0][0].numpy() - ref).max()
    print(f"\nray_feat max|diff|: float32 RoPE {err_fp32:.3g}, with the fp16 rounding {err_fp16:.3g}")
    assert err_fp32 <= 2e-6
    assert err_fp16 > 1e-5


def test_ray_heads_refused_with_a_clear_error():
    """A head count whose head dim RoPE2D cannot rotate (E / heads not divisible by 4) is refused when a ray map is
    encoded, naming the count, the width and the config key."""
    folder = os.path.join(DATA, "golden_linear")  # E = 32, 16 heads: head dim 2
    model = cut3r_torch.CUT3R.from_folder(folder)
    with pytest.raises(ValueError, match=r"ray_enc_num_heads 16 with enc_embed_dim 32.*head dim 2"):
        model.encode_ray_map(torch.zeros(1, 6, 24, 40))
    model, _, _ = load("golden_raymap_linear")
    with pytest.raises(ValueError, match=r"expected \[B, 6, H, W\]"):
        model.encode_ray_map(torch.zeros(1, 3, 24, 40))
