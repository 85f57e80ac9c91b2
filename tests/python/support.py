"""Shared pieces of the Python tests: paths from the environment ctest sets, a safetensors reader, and the frames of
the gate tests with their C++ counterpart (update_reference.cpp)."""
import json
import os
import struct
import subprocess
import tempfile

import numpy as np
import pytest

DATA = os.environ.get("AFG_TEST_DATA_DIR", os.path.join(os.path.dirname(__file__), "..", "data"))

_DTYPES = {"F32": np.float32, "F64": np.float64, "I64": np.int64}


def tool(var):
    """The executable ctest named in `var`, or a skip saying it is not built."""
    path = os.environ.get(var)
    if not path or not os.path.exists(path):
        pytest.skip(f"{var} is not set to a built executable (run through ctest)")
    return path


def read_safetensors(path):
    """{name: numpy array} of a safetensors file (8-byte header length, JSON header, little-endian data)."""
    with open(path, "rb") as f:
        blob = f.read()
    (n,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + n])
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        begin, end = info["data_offsets"]
        raw = blob[8 + n + begin : 8 + n + end]
        out[name] = np.frombuffer(raw, dtype=_DTYPES[info["dtype"]]).reshape(info["shape"])
    return out


# The stream of the gate tests: N x d state, features E and D, L layers of H heads of width dh over 1 + P keys.
SIZES = dict(N=16, d=48, E=8, D=12, L=2, H=2, dh=4, P=5)


def make_frames(dtype, frames=4, seed=7, sizes=SIZES):
    """S_0 and per frame (Ŝ, g, p, [(q, k) per layer]) as C-contiguous arrays of `dtype`."""
    rng = np.random.default_rng(seed)
    s = sizes

    def rand(*shape):
        return np.ascontiguousarray(rng.standard_normal(shape).astype(dtype))

    S0 = rand(s["N"], s["d"])
    per_frame = []
    for _ in range(frames):
        layers = [(rand(s["N"], s["H"] * s["dh"]), rand(1 + s["P"], s["H"] * s["dh"])) for _ in range(s["L"])]
        per_frame.append((rand(s["N"], s["d"]), rand(s["E"]), rand(s["D"]), layers))
    return S0, per_frame


def gate_shape(afg, sizes=SIZES):
    s = sizes
    return afg.GateShape(tokens=s["N"], channels=s["d"], image_feature_dim=s["E"], pose_feature_dim=s["D"],
                         patches=s["P"], layers=s["L"], heads=s["H"], head_dim=s["dh"])


def cpp_update(spec, dtype, S0, per_frame, sizes=SIZES):
    """The same frames through update_reference.cpp: [(S after, (alpha, beta_mean, gate_mean, update_norm))]."""
    exe = tool("AFG_UPDATE_REFERENCE")
    s = sizes
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = os.path.join(tmp, "in.bin"), os.path.join(tmp, "out.bin")
        with open(src, "wb") as f:
            f.write(S0.tobytes())
            for S_hat, g, p, layers in per_frame:
                f.write(S_hat.tobytes() + g.tobytes() + p.tobytes())
                for q, k in layers:
                    f.write(q.tobytes() + k.tobytes())
        args = [exe, spec, "f32" if dtype == np.float32 else "f64"]
        args += [str(s[k]) for k in ("N", "d", "E", "D", "L", "H", "dh", "P")]
        args += [str(len(per_frame)), src, dst]
        subprocess.run(args, check=True)
        blob = open(dst, "rb").read()
    out, off, n = [], 0, s["N"] * s["d"] * np.dtype(dtype).itemsize
    for _ in per_frame:
        S = np.frombuffer(blob[off : off + n], dtype=dtype).reshape(s["N"], s["d"])
        rep = struct.unpack("<4d", blob[off + n : off + n + 32])
        out.append((S, rep))
        off += n + 32
    return out


def py_update(afg, spec, dtype, S, per_frame, wrap=lambda a: a, to_numpy=np.array, sizes=SIZES):
    """The frames through the module, `S` (wrap(S_0)) updated in place: [(copy of S after, report, G, β)]."""
    rule = afg.Rule(spec, dtype=np.dtype(dtype).name)
    state = rule.make_state(gate_shape(afg, sizes))
    out = []
    for S_hat, g, p, layers in per_frame:
        rule.begin_frame(state)
        for layer, (q, k) in enumerate(layers):
            rule.observe_attention_layer(state, layer, wrap(q), wrap(k))
        report = rule.update(state, S, wrap(S_hat), image_feature=wrap(g), pose_feature=wrap(p))
        out.append((to_numpy(S).copy(), report, state.gate, state.beta))
    return out
