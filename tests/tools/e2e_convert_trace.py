#!/usr/bin/env python3
"""End to end: convert a golden checkpoint (.pth) with tools/convert_checkpoint.py, run `afg trace` on the converted
folder, and compare the trace with the golden trace of the PyTorch model.

    python3 tests/tools/e2e_convert_trace.py --afg build/reference/cli/afg \
        --checkpoint tests/data/checkpoints/golden_linear.pth --golden tests/data/golden_linear --rule cut3r

The trace must also be bitwise equal to `afg trace` on the golden model folder itself (same weights). Also runs
`afg info --model DIR` on the converted folder (must pass every loader check) and on a copy with truncated
weights (must fail with a one-line message naming the file).
Pass: every core tensor of the golden trace (the READMEs' list: init.*, frameTTT.feat ... .out.*) is in the afg trace
with the same dtype and shape, float tensors within max|a - b| <= tol * max(1, max|b|) (tol 1e-4, the parity tests'
bound), integer tensors equal. Extra tensors of the afg trace (e.g. frameTTT.alpha) are not compared. Exit status 0 on pass, 1 on a failure (message on stderr). Standard library only.
"""

import argparse
import json
import math
import os
import struct
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
CONVERTER = os.path.join(ROOT, "tools", "convert_checkpoint.py")
FLOAT = {"F32": ("f", 4), "F64": ("d", 8), "F16": ("e", 2)}
INT = {"I64": ("q", 8), "I32": ("i", 4), "I16": ("h", 2), "I8": ("b", 1), "U8": ("B", 1), "BOOL": ("?", 1)}


def read(path):
    with open(path, "rb") as f:
        raw = f.read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    header.pop("__metadata__", None)
    out = {}
    for name, v in header.items():
        b, e = v["data_offsets"]
        out[name] = (v["dtype"], tuple(v["shape"]), raw[8 + n + b: 8 + n + e])
    return out


def values(dtype, data):
    code, size = FLOAT.get(dtype) or INT[dtype]
    return struct.unpack(f"<{len(data) // size}{code}", data)


# The core tensors of the golden READMEs (present in every trace of every set).
CORE_INIT = ("init.state", "init.state_pos", "init.mem")
CORE_FRAME = ("feat", "pos", "g", "pose_in", "pose_out", "state_new", "beta", "gate", "state_after", "mem_after",
              "pose_raw", "out.pts3d_in_self_view", "out.conf_self", "out.rgb", "out.camera_pose",
              "out.pts3d_in_other_view", "out.conf")


def core_names(want):
    frames = sorted({n.split(".")[0] for n in want if n.startswith("frame")})
    return [n for n in CORE_INIT if n in want] + [f"{f}.{c}" for f in frames for c in CORE_FRAME
                                                  if f"{f}.{c}" in want], frames


def compare(got, want, tol):
    """[(problem)] and the worst error ratio over the golden core tensors, each of which must be in `got`."""
    problems = []
    worst = (0.0, None)
    names, _ = core_names(want)
    for name in names:
        if name not in got:
            problems.append(f"{name}: missing from the afg trace")
            continue
        dtype, shape, data = got[name]
        wd, ws, wdata = want[name]
        if (dtype, shape) != (wd, ws):
            problems.append(f"{name}: {dtype}{list(shape)} vs golden {wd}{list(ws)}")
            continue
        a, b = values(dtype, data), values(wd, wdata)
        if dtype in FLOAT:
            scale = max([1.0] + [abs(v) for v in b if math.isfinite(v)])
            err = max([0.0] + [abs(x - y) if math.isfinite(x) and math.isfinite(y) else
                               (0.0 if (x == y or (math.isnan(x) and math.isnan(y))) else math.inf)
                               for x, y in zip(a, b)])
            ratio = err / (tol * scale)
            if ratio > worst[0]:
                worst = (ratio, name)
            if ratio > 1.0:
                problems.append(f"{name}: max|a-b| = {err:.3g} > {tol:g} * {scale:.3g}")
        elif a != b:
            problems.append(f"{name}: integer values differ")
    return problems, worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--afg", required=True, help="the afg executable")
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--golden", required=True, help="golden folder with inputs.safetensors and trace_<rule>.safetensors")
    ap.add_argument("--rule", default="cut3r")
    ap.add_argument("--tolerance", type=float, default=1e-4)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="afg-e2e-") as tmp:
        model = os.path.join(tmp, "model")
        r = subprocess.run([sys.executable, CONVERTER, args.checkpoint, "--out", model], capture_output=True,
                           text=True)
        if r.returncode != 0:
            print(f"e2e: conversion failed: {r.stderr.strip()}", file=sys.stderr)
            return 1
        # afg info on the converted folder: every loader check passes ...
        r = subprocess.run([args.afg, "info", "--model", model], capture_output=True, text=True)
        if r.returncode != 0 or "loader checks passed" not in r.stdout:
            print(f"e2e: afg info --model {model} failed ({r.returncode}): {r.stderr.strip()}", file=sys.stderr)
            return 1
        # ... and on a copy whose weights are truncated it fails with one line, naming the file
        broken = os.path.join(tmp, "broken")
        os.makedirs(broken)
        with open(os.path.join(model, "config.json"), "rb") as f, open(os.path.join(broken, "config.json"), "wb") as g:
            g.write(f.read())
        with open(os.path.join(model, "weights.safetensors"), "rb") as f:
            data = f.read()
        with open(os.path.join(broken, "weights.safetensors"), "wb") as g:
            g.write(data[: len(data) - 1000])
        r = subprocess.run([args.afg, "info", "--model", broken], capture_output=True, text=True)
        lines = r.stderr.strip().splitlines()
        if r.returncode != 1 or len(lines) != 1 or "weights.safetensors" not in lines[0]:
            print(f"e2e: afg info on truncated weights: status {r.returncode}, stderr {r.stderr!r}", file=sys.stderr)
            return 1
        trace = os.path.join(tmp, "trace.safetensors")
        cmd = [args.afg, "trace", "--model", model, "--inputs", os.path.join(args.golden, "inputs.safetensors"),
               "--rule", args.rule, "--out", trace]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            print(f"e2e: {' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()}", file=sys.stderr)
            return 1
        got = read(trace)
        # the converted folder and the golden folder (the same weights, bitwise) must give bitwise the same trace
        if os.path.exists(os.path.join(args.golden, "weights.safetensors")):
            ref_trace = os.path.join(tmp, "trace_golden_model.safetensors")
            cmd[3] = args.golden
            cmd[-1] = ref_trace
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                print(f"e2e: {' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()}", file=sys.stderr)
                return 1
            ref = read(ref_trace)
            if list(ref) != list(got) or any(ref[k] != got[k] for k in ref):
                bad = [k for k in ref if k not in got or ref[k] != got[k]]
                print(f"e2e: the converted model's trace differs from the golden model folder's: {bad[:5]}",
                      file=sys.stderr)
                return 1
        want = read(os.path.join(args.golden, f"trace_{args.rule}.safetensors"))
        names, frames = core_names(want)
        problems, worst = compare(got, want, args.tolerance)
        if len(frames) < 2 or len(names) < len(CORE_INIT) + len(frames) * len(CORE_FRAME):
            problems.append(f"the golden trace holds only {len(names)} core tensors over {len(frames)} frames")
        if problems:
            print(f"e2e: {len(problems)} problems, e.g. " + "; ".join(problems[:5]), file=sys.stderr)
            return 1
        print(f"e2e: {os.path.basename(args.checkpoint)} -> afg info, afg trace --rule {args.rule}: {len(names)} core "
              f"tensors over {len(frames)} frames match trace_{args.rule} (worst {worst[0]:.3g} of the bound, "
              f"{worst[1]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
