#!/usr/bin/python3
"""Golden traces of CUT3R's ray-map query path, made with the upstream code (tests/data/golden_raymap_{linear,dpt}).

    /usr/bin/python3 tests/data/make_golden_raymap.py --repo /tmp/cut3r --out tests/data

--repo is a work tree of CUT3R/CUT3R (`git archive` of the fetched mirror into /tmp); it is imported at run time and
none of it is in this repository. The CPU shims (transformers / accelerate / einops stubs, the SDPA formula, the cuRoPE2D
kernel restated on the CPU) come from ../shared/torch_anchor/anchor_env.py (--anchor).

What runs (all upstream, unmodified, src/dust3r/model.py):
  image frames   ARCroco3DStereo.forward_recurrent(views, ret_state=True): the recurrent loop, cut3r update; the state
                 and pose memory before and after every frame come from its all_state_args
  queries        ARCroco3DStereo.inference_step(view, state_feat, state_pos, init_state_feat, mem, init_mem) on the
                 state after frame t: _encode_ray_map (patch_embed_ray_map, enc_blocks_ray_map, enc_norm_ray_map),
                 pose_in = pose_retriever.inquire(mean of the ray tokens, mem), the decoder against S, the heads;
                 it returns the heads' outputs and writes neither S nor mem
  ray maps       src/dust3r/datasets/base/base_multiview_dataset.py get_ray_map(c2w_first, c2w_view, K, h, w), float64,
                 then float32 (as the dataset stores view["ray_map"]); the function is read from the file and run alone
                 (the module itself imports the training data stack)

Model choices (config.json "source" records them): enc_embed_dim 64, so that the ray encoder's 16 hard-coded heads
have head dim 4, the smallest cuRoPE2D rotates; patch_embed_cls 'PatchEmbedDust3R', because inference_step hands
_encode_ray_map the Python list `shapes` as true_shape, which ManyAR_PatchEmbed's `true_shape.shape == (B, 2)` assert
rejects (PatchEmbedDust3R ignores true_shape; for landscape inputs both give the same tokens, golden README); the DPT
widths reduced as in golden_dpt (feature_dim 8, last_dim 4, layer_dims [4, 8, 12, 16]); weights: the model's own init
after torch.manual_seed(seed), then every parameter += N(0, 0.02) (torch.Generator seed + 1, named_parameters order).
"""
import argparse
import ast
import json
import math
import os
import sys

sys.dont_write_bytecode = True
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
FRAMES = 5          # image frames
QUERIES = (         # (after frame t, camera name): the state after frame t is read
    (0, "first"), (2, "first"), (2, "own2"), (2, "unseen"), (4, "unseen"), (4, "own4"), (4, "first"))

SETS = {
    "golden_raymap_linear": dict(head="linear", H=24, W=40, patch=8, seed=2234, frame_seed=601),
    "golden_raymap_dpt": dict(head="dpt", H=32, W=48, patch=16, seed=2235, frame_seed=602),
}
DPT_WIDTHS = dict(feature_dim=8, last_dim=4, layer_dims=[4, 8, 12, 16])


def constructor(s):
    return ("ARCroco3DStereo(ARCroco3DStereoConfig(state_size=16, state_pe='2d', pos_embed='RoPE100', rgb_head=True, "
            "pose_head=True, patch_embed_cls='PatchEmbedDust3R', img_size=({H}, {W}), head_type='{head}', "
            "output_mode='pts3d+pose', depth_mode=('exp', -inf, inf), conf_mode=('exp', 1, inf), "
            "pose_mode=('exp', -inf, inf), enc_embed_dim=64, enc_depth=2, enc_num_heads=2, dec_embed_dim=16, "
            "dec_depth=4, dec_num_heads=2, landscape_only=False, state_dec_num_heads=2, local_mem_size=8, "
            "ray_enc_depth=2, patch_size={patch}))").format(**s)


def frames_u8(seed, T, H, W):
    """Seeded smooth RGB patterns (sums of random plane waves), uint8 [T, 3, H, W]."""
    import numpy as np
    rng = np.random.default_rng(seed)
    yy, xx = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    out = np.zeros((T, 3, H, W), np.uint8)
    for t in range(T):
        for c in range(3):
            v = np.zeros((H, W))
            for _ in range(3):
                fy, fx, ph = rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(0, 2 * math.pi)
                v += np.sin(fy * yy + fx * xx + ph)
            out[t, c] = np.clip(127.5 + 40 * v, 0, 255).astype(np.uint8)
    return out


def load_get_ray_map(repo):
    """get_ray_map from the dataset module's source, executed on its own (it needs numpy only)."""
    import numpy as np
    path = os.path.join(repo, "src/dust3r/datasets/base/base_multiview_dataset.py")
    tree = ast.parse(open(path).read())
    fn = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "get_ray_map")
    ns = {"np": np}
    exec(compile(ast.Module(body=[fn], type_ignores=[]), path, "exec"), ns)
    return ns["get_ray_map"]


def rot(axis, deg):
    import numpy as np
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def pose7_to_c2w(p):
    """[t, q_wxyz] -> 4x4 float64 (the quaternion normalised)."""
    import numpy as np
    t, q = np.asarray(p[:3], np.float64), np.asarray(p[3:], np.float64)
    w, x, y, z = q / np.linalg.norm(q)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R, t
    return m


def make_set(name, s, args, out_dir):
    import numpy as np
    import torch
    from dust3r.model import ARCroco3DStereo, ARCroco3DStereoConfig  # noqa: F401  (the constructor string uses both)
    import dust3r.heads.dpt_head as dpt_head
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    sys.path.insert(0, os.path.join(ROOT, "train"))
    import cut3r_config
    import safetensors_np

    torch.set_num_threads(1)
    inf = math.inf  # noqa: F841  (the constructor string's -inf / inf)
    if s["head"] == "dpt":  # reduced widths: every DPTOutputAdapter_fix the head builds gets them
        base_init = dpt_head.DPTOutputAdapter_fix.__init__

        def reduced(self, *a, **kw):
            kw.update(DPT_WIDTHS)
            base_init(self, *a, **kw)
        dpt_head.DPTOutputAdapter_fix.__init__ = reduced
    torch.manual_seed(s["seed"])
    text = constructor(s)
    model = eval(text)
    if s["head"] == "dpt":
        dpt_head.DPTOutputAdapter_fix.__init__ = base_init
    model.eval()
    gen = torch.Generator().manual_seed(s["seed"] + 1)
    with torch.no_grad():
        for _, p in model.named_parameters():
            p.add_(torch.randn(p.shape, generator=gen) * 0.02)
    H, W, T = s["H"], s["W"], FRAMES
    get_ray_map = load_get_ray_map(args.repo)

    u8 = frames_u8(s["frame_seed"], T, H, W)
    imgs = (torch.from_numpy(u8).float() / 255 - 0.5) / 0.5
    nan_ray = torch.full((1, H, W, 6), torch.nan)

    def image_view(t):
        return dict(img=imgs[t][None], ray_map=nan_ray, true_shape=torch.tensor([[H, W]]), idx=t,
                    instance=[str(t)], img_mask=torch.tensor([True]), ray_mask=torch.tensor([False]),
                    update=torch.tensor([True]), reset=torch.tensor([False]))

    with torch.no_grad():
        ress, _, states = model.forward_recurrent([image_view(t) for t in range(T)], "cpu", ret_state=True)
    # states[0]: before frame 0 (after _init_state), states[t + 1]: after frame t; (state_feat, state_pos, init, mem, init_mem)

    # cameras in the first frame's coordinates (c2w relative to frame 0; frame 0's camera is the identity)
    f = 0.9 * W
    Kmat = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    cams = {"first": np.eye(4)}
    for t in (2, 4):
        cams[f"own{t}"] = pose7_to_c2w(ress[t]["camera_pose"][0].detach().numpy())
    unseen = np.eye(4)
    unseen[:3, :3] = rot(1, 25.0) @ rot(0, -10.0)
    unseen[:3, 3] = [0.4, -0.1, 0.3]
    cams["unseen"] = unseen

    inputs, trace, debug = {}, {}, {}
    npy = lambda x: x.detach().numpy().copy()  # noqa: E731
    for t in range(T):
        inputs[f"frame{t:03d}.img"] = npy(imgs[t])
    inputs["camera.intrinsics"] = Kmat.astype(np.float32)
    trace["init.state"] = npy(states[0][0][0])
    trace["init.state_pos"] = npy(states[0][1][0])
    trace["init.mem"] = npy(states[0][3][0])
    for t in range(T):
        r = ress[t]
        trace[f"frame{t:03d}.state_before"] = npy(states[t][0][0])
        trace[f"frame{t:03d}.state_after"] = npy(states[t + 1][0][0])
        trace[f"frame{t:03d}.mem_after"] = npy(states[t + 1][3][0])
        for k in ("pts3d_in_self_view", "conf_self", "rgb", "camera_pose", "pts3d_in_other_view", "conf"):
            trace[f"frame{t:03d}.out.{k}"] = npy(r[k][0])

    # observation-only taps of the ray encoder and the pose read
    taps = {}
    hooks = [model.patch_embed_ray_map.register_forward_hook(lambda m, i, o: taps.__setitem__("ray_patch_embed", o[0])),
             model.enc_norm_ray_map.register_forward_hook(lambda m, i, o: taps.__setitem__("ray_feat", o)),
             model.dec_norm_state.register_forward_hook(lambda m, i, o: taps.__setitem__("state_new", o)),
             model.dec_norm.register_forward_hook(lambda m, i, o: taps.__setitem__("dec", o))]
    for b, blk in enumerate(model.enc_blocks_ray_map):
        hooks.append(blk.register_forward_hook(lambda m, i, o, b=b: taps.__setitem__(f"ray_enc.{b}", o)))
    orig_inquire = model.pose_retriever.inquire

    def inquire(q, mem):
        out = orig_inquire(q, mem)
        taps["g"], taps["pose_in"] = q, out
        return out
    model.pose_retriever.inquire = inquire
    for n, (t, cam) in enumerate(QUERIES):
        c2w = cams[cam]
        rm = get_ray_map(np.eye(4), c2w, Kmat, H, W).astype(np.float32)  # [H, W, 6]: c2w already relative to frame 0
        view = dict(img=torch.zeros(1, 3, H, W), ray_map=torch.from_numpy(rm)[None], true_shape=torch.tensor([[H, W]]),
                    idx=t, instance=[f"q{n}"], img_mask=torch.tensor([False]), ray_mask=torch.tensor([True]),
                    update=torch.tensor([False]), reset=torch.tensor([False]))
        st = states[t + 1]
        before = [x.clone() for x in (st[0], st[3])]
        taps.clear()
        with torch.no_grad():
            res, _ = model.inference_step(view, st[0], st[1], st[2], st[3], st[4])
        assert all(torch.equal(a, b) for a, b in zip(before, (st[0], st[3]))), "inference_step wrote S or mem"
        q = f"query{n:03d}"
        inputs[f"{q}.camera_to_first"] = c2w.astype(np.float32)
        inputs[f"{q}.ray_map"] = rm.transpose(2, 0, 1).copy()  # [6, H, W] as the encoder takes it
        inputs[f"{q}.after_frame"] = np.array([t], np.int64)
        trace[f"{q}.ray_feat"] = npy(taps["ray_feat"][0])
        trace[f"{q}.g"] = npy(taps["g"][0, 0])
        trace[f"{q}.pose_in"] = npy(taps["pose_in"][0, 0])
        trace[f"{q}.pose_out"] = npy(taps["dec"][0, 0])
        trace[f"{q}.state_new"] = npy(taps["state_new"][0])
        for k in ("pts3d_in_self_view", "conf_self", "rgb", "camera_pose", "pts3d_in_other_view", "conf"):
            trace[f"{q}.out.{k}"] = npy(res[k][0])
        debug[f"{q}.ray_patch_embed"] = npy(taps["ray_patch_embed"][0])
        for b in range(len(model.enc_blocks_ray_map)):
            debug[f"{q}.ray_enc.{b}.out"] = npy(taps[f"ray_enc.{b}"][0])
    for h in hooks:
        h.remove()
    model.pose_retriever.inquire = orig_inquire

    # the same query path through the batched model(views) entry is not used: inference_step is what CUT3R's
    # demo-style "render a novel view" calls; the check below is that a second run reproduces everything bitwise
    folder = os.path.join(out_dir, name)
    os.makedirs(folder, exist_ok=True)
    sd = {k: v.detach().numpy() for k, v in model.state_dict().items()}
    shapes = {k: list(v.shape) for k, v in sd.items()}
    cfgm = cut3r_config.build_model_config(cut3r_config.parse_constructor(text), shapes, warn=lambda w: None)
    commit = open(os.path.join(args.repo, ".cut3r_commit")).read().strip() if os.path.exists(
        os.path.join(args.repo, ".cut3r_commit")) else "unknown"
    config = {"name": name,
              "source": {"code": f"CUT3R/CUT3R @ {commit} (unmodified), CPU torch {torch.__version__} with the "
                                 "torch_anchor shims", "frames": "ARCroco3DStereo.forward_recurrent (cut3r update)",
                         "queries": "ARCroco3DStereo.inference_step on the state after the given frame",
                         "ray_map": "datasets/base/base_multiview_dataset.py get_ray_map (float64 -> float32)",
                         "constructor": text, "generator": "tests/data/make_golden_raymap.py",
                         "dpt_widths": DPT_WIDTHS if s["head"] == "dpt" else None},
              "model": cfgm,
              "inputs": {"T": T, "H": H, "W": W, "frame_seed": s["frame_seed"], "weights_seed": s["seed"],
                         "queries": [{"after_frame": t, "camera": c} for t, c in QUERIES]}}
    with open(os.path.join(folder, "config.json"), "w") as fh:
        json.dump(config, fh, indent=1)
    safetensors_np.write(os.path.join(folder, "weights.safetensors"), sd)
    safetensors_np.write(os.path.join(folder, "inputs.safetensors"), inputs)
    safetensors_np.write(os.path.join(folder, "trace.safetensors"), trace)
    safetensors_np.write(os.path.join(folder, "debug_layers.safetensors"), debug)
    print(f"{name}: {len(trace)} trace tensors, {len(inputs)} inputs, {sum(v.size for v in sd.values())} weights")
    return trace


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repo", default="/tmp/cut3r", help="CUT3R/CUT3R work tree (src/ inside)")
    ap.add_argument("--anchor", default=os.path.join(ROOT, "..", "shared", "torch_anchor"),
                    help="folder of anchor_env.py")
    ap.add_argument("--out", default=HERE, help="where the golden_raymap_* folders go")
    ap.add_argument("--check", action="store_true", help="run twice and require bitwise-equal traces")
    a = ap.parse_args()
    sys.path.insert(0, os.path.abspath(a.anchor))
    import anchor_env
    anchor_env.install()
    sys.path.insert(0, os.path.join(a.repo, "src"))
    sys.path.insert(0, os.path.join(a.repo, "src", "croco"))
    import numpy as np
    for name, s in SETS.items():
        t1 = make_set(name, s, a, a.out)
        if a.check:
            import tempfile
            with tempfile.TemporaryDirectory() as d:
                t2 = make_set(name, s, a, d)
            assert all(np.array_equal(t1[k], t2[k]) for k in t1), f"{name}: a second run differs"
            print(f"{name}: a second run is bitwise equal")


if __name__ == "__main__":
    main()
