"""The PyTorch port and the C++ port (`afg trace`) agree on a model the training script produces: a `tiny`-preset model
(train.py's preset; weights from train.py's init plus noise so that no bias or norm is at its initial value) goes
through save_checkpoint -> tools/convert_checkpoint.py -> `afg trace`, and every core tensor of every frame matches
cut3r_torch.trace within max|a - b| <= 1e-4 * max(1, max|b|), for the cut3r and ttt3r rules; and the same for the
shipped trained model (models/cut3r-small) at its input size."""

import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
torch = pytest.importorskip("torch")
import cut3r_torch  # noqa: E402
import safetensors_np  # noqa: E402
import train  # noqa: E402

AFG = os.environ.get("AFG_CLI")
pytestmark = pytest.mark.skipif(not AFG, reason="AFG_CLI (the afg binary) is not set")
H, W, T = 48, 64, 5


def write_frames(tmp, rng, h, w, block):
    """T frames [3, h, w] of smooth noise in [-1, 1] (blocks of block x block), frame 3 a duplicate of frame 2, written
    to tmp/inputs.safetensors; returns them in order."""
    frames = {}
    for t in range(T):
        x = rng.standard_normal((3, h // block, w // block)).astype(np.float32)
        frames[f"frame{t:03d}.img"] = np.tanh(np.kron(x, np.ones((block, block), np.float32)))
    frames["frame003.img"] = frames["frame002.img"]  # a duplicate frame
    safetensors_np.write(str(tmp / "inputs.safetensors"), frames)
    return [frames[k] for k in sorted(frames)]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("agree")
    torch.set_num_threads(1)
    model = cut3r_torch.CUT3R(train.model_config("tiny"))
    train.init_weights(model, 5)
    g = torch.Generator().manual_seed(6)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.05)
    model.save_checkpoint(str(tmp / "m.pth"), (H, W))
    r = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "convert_checkpoint.py"), str(tmp / "m.pth"),
                        "--out", str(tmp / "model"), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return tmp, model, write_frames(tmp, np.random.default_rng(7), H, W, 4)


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """The shipped model (models/cut3r-small) in the port, and T frames at its input size (a rendered-looking pattern:
    smooth noise with a duplicate frame)."""
    tmp = tmp_path_factory.mktemp("shipped")
    torch.set_num_threads(1)
    folder = os.path.join(ROOT, "models", "cut3r-small")
    model = cut3r_torch.CUT3R.from_folder(folder).eval()
    h, w = model.c.raw["img_size_ctor"]
    return tmp, folder, model, write_frames(tmp, np.random.default_rng(8), h, w, 8)


@pytest.mark.parametrize("weights", ["noisy-tiny", "shipped"])
@pytest.mark.parametrize("rule", ["cut3r", "ttt3r"])
def test_afg_trace_matches_the_port(request, weights, rule):
    if weights == "shipped":
        tmp, model_dir, model, frames = request.getfixturevalue("shipped")
    else:
        tmp, model, frames = request.getfixturevalue("folder")
        model_dir = str(tmp / "model")
    out = tmp / f"trace_{rule}.safetensors"
    r = subprocess.run([AFG, "trace", "--model", model_dir, "--inputs", str(tmp / "inputs.safetensors"),
                        "--rule", rule, "--out", str(out), "--threads", "1"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    cpp = safetensors_np.read(str(out))
    mine = cut3r_torch.trace(model, frames, rule)
    worst, compared = {}, 0
    for name, ref in mine.items():
        assert name in cpp, f"afg trace lacks {name}"
        got = cpp[name]
        assert got.shape == ref.shape, name
        if ref.dtype == np.int64:
            assert np.array_equal(got, ref), name
            continue
        err = float(np.abs(got.astype(np.float64) - ref).max())
        scale = max(1.0, float(np.abs(ref).max()))
        assert err <= 1e-4 * scale, f"{name}: max|diff| {err:.3g} > {1e-4 * scale:.3g}"
        kind = name.split(".", 1)[1] if name.startswith("frame") else name
        worst[kind] = max(worst.get(kind, 0.0), err / scale)
        compared += 1
    print(f"\nafg trace vs PyTorch ({weights}, {rule}): {compared} tensors; worst: " +
          " ".join(f"{k}={v:.1e}" for k, v in sorted(worst.items())))
    assert compared == 2 + T * 16  # init.state, init.mem; 16 float tensors per frame (positions compared exactly)
