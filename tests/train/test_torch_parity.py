"""The PyTorch port (train/cut3r_torch.py) against the golden traces of the real code: every core tensor of every frame
within max|a - b| <= 1e-4 * max(1, max|b|) (the C++ port's bound, tests/reference/golden.hpp), rules cut3r and ttt3r.
Prints the worst max|a - b| / max(1, max|b|) per tensor kind."""

import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
torch = pytest.importorskip("torch")
import cut3r_torch  # noqa: E402
import safetensors_np  # noqa: E402

DATA = os.path.join(ROOT, "tests", "data")
BOUND = 1e-4
SETS = ("golden_linear", "golden_dpt")
RULES = ("cut3r", "ttt3r")


def is_core(name):
    if name.startswith("init."):
        return True
    if not name.startswith("frame") or "." not in name:
        return False
    t = name.split(".", 1)[1]
    return t in cut3r_torch.FRAME_NAMES or t == "alpha" or t.startswith("out.")


def run(golden, rule):
    folder = os.path.join(DATA, golden)
    model = cut3r_torch.CUT3R.from_folder(folder)
    inputs = safetensors_np.read(os.path.join(folder, "inputs.safetensors"))
    frames = [inputs[k] for k in sorted(inputs) if k.endswith(".img")]
    return cut3r_torch.trace(model, frames, rule), safetensors_np.read(os.path.join(folder, f"trace_{rule}.safetensors"))


def compare(mine, gold, keep):
    """Every golden tensor `keep` accepts against the port's: (failures, worst relative error per kind, count)."""
    worst, failures, compared = {}, [], 0
    for name, ref in gold.items():
        if not keep(name):
            continue
        assert name in mine, f"the port's trace lacks {name}"
        got = mine[name]
        assert got.shape == ref.shape, f"{name}: shape {got.shape}, golden {ref.shape}"
        if ref.dtype == np.int64:
            assert np.array_equal(got, ref), f"{name}: positions differ"
            continue
        diff = np.abs(got.astype(np.float64) - ref.astype(np.float64))
        err = float(diff.max()) if np.isfinite(diff).all() else float("inf")
        scale = max(1.0, float(np.abs(ref).max()))
        if not err <= BOUND * scale:
            failures.append(f"{name}: max|diff| {err:.3g} > {BOUND * scale:.3g}")
        kind = name.split(".", 1)[1] if "." in name and not name.startswith("init.") else name
        worst[kind] = max(worst.get(kind, 0.0), err / scale)
        compared += 1
    return failures, worst, compared


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("golden", SETS)
def test_parity(golden, rule):
    torch.set_num_threads(1)
    mine, gold = run(golden, rule)
    failures, worst, compared = compare(mine, gold, is_core)
    print(f"\n{golden} {rule}: {compared} tensors; worst max|a-b|/max(1,max|b|): " +
          " ".join(f"{k}={v:.2e}" for k, v in sorted(worst.items())))
    assert compared >= 100, f"only {compared} tensors compared"
    assert not failures, "; ".join(failures[:5])


def test_fp16_rounding_is_what_matches():
    """The encoder's fp16 cast around RoPE is reproduced: without it feat moves by more than the bound would hide
    at the golden's precision (the golden README measures 3.9e-4 on the outputs)."""
    torch.set_num_threads(1)
    folder = os.path.join(DATA, "golden_linear")
    model = cut3r_torch.CUT3R.from_folder(folder)
    for b in model.enc_blocks:
        b.attn.fp16 = False
    inputs = safetensors_np.read(os.path.join(folder, "inputs.safetensors"))
    gold = safetensors_np.read(os.path.join(folder, "trace_cut3r.safetensors"))
    mine = cut3r_torch.trace(model, [inputs["frame000.img"]], "cut3r")
    err = np.abs(mine["frame000.feat"] - gold["frame000.feat"]).max()
    assert err > 1e-4, f"feat without the fp16 cast differs by only {err:.2e}"
