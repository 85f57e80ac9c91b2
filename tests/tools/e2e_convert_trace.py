#!/usr/bin/env python3
"""End to end: convert a golden checkpoint (.pth) with tools/convert_checkpoint.py, run `afg trace` on the converted
folder, and compare the trace with the golden trace of the PyTorch model.

    python3 tests/tools/e2e_convert_trace.py --afg build/reference/cli/afg \
        --checkpoint tests/data/checkpoints/golden_linear.pth --golden tests/data/golden_linear --rule cut3r

Pass: every tensor of the produced trace exists in the golden trace with the same dtype and shape, float tensors
within max|a - b| <= tol * max(1, max|b|) (tol 1e-4, the parity tests' bound), integer tensors equal, and every
frame's state_after is present. Exit status 0 on pass, 1 on a failure (message on stderr). Standard library only.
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


def compare(got, want, tol):
    """[(problem)] and the worst error ratio over the float tensors."""
    problems = []
    worst = (0.0, None)
    for name, (dtype, shape, data) in got.items():
        if name not in want:
            problems.append(f"{name}: not in the golden trace")
            continue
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
        trace = os.path.join(tmp, "trace.safetensors")
        cmd = [args.afg, "trace", "--model", model, "--inputs", os.path.join(args.golden, "inputs.safetensors"),
               "--rule", args.rule, "--out", trace]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            print(f"e2e: {' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()}", file=sys.stderr)
            return 1
        got = read(trace)
        want = read(os.path.join(args.golden, f"trace_{args.rule}.safetensors"))
        frames = sorted({n.split(".")[0] for n in want if n.startswith("frame")})
        missing = [f"{f}.state_after" for f in frames if f"{f}.state_after" not in got]
        problems, worst = compare(got, want, args.tolerance)
        if missing:
            problems.append(f"missing {missing[:3]}")
        if problems:
            print(f"e2e: {len(problems)} problems, e.g. " + "; ".join(problems[:5]), file=sys.stderr)
            return 1
        print(f"e2e: {os.path.basename(args.checkpoint)} -> afg trace --rule {args.rule}: {len(got)} tensors over "
              f"{len(frames)} frames match trace_{args.rule} (worst {worst[0]:.3g} of the bound, {worst[1]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
