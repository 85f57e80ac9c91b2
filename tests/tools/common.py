"""Shared paths and helpers of the converter tests (python3 standard library only)."""

import json
import os
import struct
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
TOOLS = os.path.join(ROOT, "tools")
DATA = os.path.join(ROOT, "tests", "data")
CHECKPOINTS = os.path.join(DATA, "checkpoints")
CONVERTER = os.path.join(TOOLS, "convert_checkpoint.py")

for p in (TOOLS, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

GOLDEN = {
    "linear": (os.path.join(CHECKPOINTS, "golden_linear.pth"), os.path.join(DATA, "golden_linear")),
    "linear_legacy": (os.path.join(CHECKPOINTS, "golden_linear_legacy.pth"), os.path.join(DATA, "golden_linear")),
    "dpt": (os.path.join(CHECKPOINTS, "golden_dpt.pth"), os.path.join(DATA, "golden_dpt")),
}

# config.json "model" keys whose golden value is a note about how the golden set was made, which a converter cannot
# know (the golden DPT widths were reduced by the harness that wrote them); every other key must be reproduced.
NOT_REPRODUCIBLE = {
    "dpt_head.note": "free text of the golden harness ('widths reduced by the harness (size budget)'); the converter "
                     "writes what it can tell from the tensors (widths differ from CUT3R's hard-coded ones)",
}


def run_converter(*args):
    """Runs the CLI as a user would; returns the CompletedProcess (text mode)."""
    return subprocess.run([sys.executable, CONVERTER, *args], capture_output=True, text=True, timeout=300)


def run_converter_in_process(*args):
    """Calls the CLI's main() in this process (no interpreter start-up); same CompletedProcess-like result."""
    import contextlib
    import io
    import convert_checkpoint
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = convert_checkpoint.main(list(args))
    return subprocess.CompletedProcess([CONVERTER, *args], code, out.getvalue(), err.getvalue())


def golden_constructor(folder):
    with open(os.path.join(folder, "config.json")) as f:
        return json.load(f)["source"]["constructor"]


def read_tensors(path):
    """[(name, dtype, shape, bytes)] of a safetensors file, in file order."""
    with open(path, "rb") as f:
        raw = f.read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    header.pop("__metadata__", None)
    base = 8 + n
    out = []
    for name, v in header.items():
        b, e = v["data_offsets"]
        out.append((name, v["dtype"], tuple(v["shape"]), raw[base + b: base + e]))
    return out


def diff_json(a, b, path=""):
    """Differences between two JSON values, key by key: [(path, a, b)]; int vs float of equal value counts as equal
    only when both are numbers of the same JSON kind."""
    out = []
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(b) + [k for k in a if k not in b]:
            p = f"{path}.{k}" if path else k
            if k not in a:
                out.append((p, "<missing>", b[k]))
            elif k not in b:
                out.append((p, a[k], "<missing>"))
            else:
                out += diff_json(a[k], b[k], p)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            out += diff_json(x, y, f"{path}[{i}]")
    elif a != b or type(a) is not type(b):
        out.append((path, a, b))
    return out
