"""The port's torch.save checkpoint goes through tools/convert_checkpoint.py into a model folder (the path a released
checkpoint takes) that loads back with the same tensors and the same outputs; bad weights are rejected by name."""

import json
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

DATA = os.path.join(ROOT, "tests", "data")
IMG_HW = {"golden_linear": (24, 40), "golden_dpt": (32, 48)}


@pytest.mark.parametrize("golden", sorted(IMG_HW))
def test_save_convert_load(golden, tmp_path):
    torch.set_num_threads(1)
    folder = os.path.join(DATA, golden)
    model = cut3r_torch.CUT3R.from_folder(folder)
    model.save_checkpoint(str(tmp_path / "model.pth"), IMG_HW[golden], {"epoch": 3})
    out = tmp_path / "folder"
    r = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "convert_checkpoint.py"), str(tmp_path / "model.pth"),
                        "--out", str(out), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    got = safetensors_np.read(str(out / "weights.safetensors"))
    ref = safetensors_np.read(os.path.join(folder, "weights.safetensors"))
    assert list(got) == list(model.state_dict())
    assert set(got) == set(ref)
    for k in ref:
        assert np.array_equal(got[k].reshape(-1), ref[k].reshape(-1)), k
    cfg = json.load(open(out / "config.json"))["model"]
    gold_cfg = json.load(open(os.path.join(folder, "config.json")))["model"]
    for key in ("enc_embed_dim", "enc_depth", "enc_num_heads", "dec_embed_dim", "dec_depth", "dec_num_heads",
                "state_dec_num_heads", "state_size", "local_mem_size", "patch_size", "head_type", "img_size_ctor",
                "pose_retriever", "conf_mode", "rgb_head"):
        assert cfg[key] == gold_cfg[key], key
    back = cut3r_torch.CUT3R.from_folder(str(out))
    inputs = safetensors_np.read(os.path.join(folder, "inputs.safetensors"))
    frames = [inputs["frame000.img"], inputs["frame001.img"]]
    a, b = cut3r_torch.trace(model, frames), cut3r_torch.trace(back, frames)
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_missing_tensor_is_named(tmp_path):
    folder = os.path.join(DATA, "golden_linear")
    arrays = safetensors_np.read(os.path.join(folder, "weights.safetensors"))
    del arrays["dec_norm.weight"]
    model = cut3r_torch.CUT3R(json.load(open(os.path.join(folder, "config.json")))["model"])
    with pytest.raises(KeyError, match="dec_norm.weight"):
        model.load_arrays(arrays)


def test_wrong_shape_is_named():
    folder = os.path.join(DATA, "golden_linear")
    arrays = safetensors_np.read(os.path.join(folder, "weights.safetensors"))
    arrays["decoder_embed.weight"] = np.zeros((16, 31), np.float32)
    model = cut3r_torch.CUT3R(json.load(open(os.path.join(folder, "config.json")))["model"])
    with pytest.raises(ValueError, match="decoder_embed.weight"):
        model.load_arrays(arrays)


def test_safetensors_roundtrip(tmp_path):
    t = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.array([-1, 7], np.int64),
         "c": np.arange(4, dtype=np.uint8)}
    safetensors_np.write(str(tmp_path / "x.safetensors"), t, {"k": "v"})
    back = safetensors_np.read(str(tmp_path / "x.safetensors"))
    assert list(back) == list(t)
    for k in t:
        assert back[k].dtype == t[k].dtype and np.array_equal(back[k], t[k])
    (tmp_path / "bad.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{")
    with pytest.raises(safetensors_np.SafetensorsError, match="exceeds"):
        safetensors_np.read(str(tmp_path / "bad.safetensors"))
