"""train/graft.py: the named parameters come from one folder, every other one from the other, bit for bit; with
--share, each grafted parameter is that share of the one folder's weights and the rest of the other's; folders of
different architectures, prefixes that name nothing and shares outside (0, 1] are refused with the reason."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
import safetensors_np  # noqa: E402

NAMES = {"patch_embed.proj.weight": (4, 3), "patch_embed_ray_map.proj.weight": (4, 3), "enc_blocks.0.w": (2, 2),
         "dec_blocks.0.w": (2, 2), "downstream_head.proj.bias": (5,)}


def folder(path, seed, width=8):
    rng = np.random.default_rng(seed)
    os.makedirs(path)
    with open(path / "config.json", "w") as f:
        json.dump({"name": "model", "model": {"enc_embed_dim": width, "dec_depth": 2}}, f)
    w = {k: rng.standard_normal(s).astype(np.float32) for k, s in NAMES.items()}
    safetensors_np.write(str(path / "weights.safetensors"), w, {"source": f"folder {seed}"})
    return w


def graft(*args):
    return subprocess.run([sys.executable, os.path.join(ROOT, "train", "graft.py"), *map(str, args)],
                          capture_output=True, text=True)


def test_graft_takes_the_named_parameters(tmp_path):
    a, b = folder(tmp_path / "a", 1), folder(tmp_path / "b", 2)
    r = graft("--model", tmp_path / "a", "--take-from", tmp_path / "b", "--prefixes", "patch_embed.,enc_blocks.",
              "--out", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    out = safetensors_np.read(str(tmp_path / "out" / "weights.safetensors"))
    assert list(out) == list(NAMES)
    for k in NAMES:
        expected = b[k] if k in ("patch_embed.proj.weight", "enc_blocks.0.w") else a[k]
        assert np.array_equal(out[k], expected), k
    assert safetensors_np.metadata(str(tmp_path / "out" / "weights.safetensors")) == {"source": "folder 1"}
    with open(tmp_path / "out" / "config.json") as f, open(tmp_path / "a" / "config.json") as g:
        assert json.load(f) == json.load(g)


def test_graft_share_averages_the_weights(tmp_path):
    """--share 0.25 without --prefixes: every parameter 0.75 of --model's plus 0.25 of --take-from's (worked out here
    in float64 and rounded once), so neither folder's own weights and not their plain mean."""
    a, b = folder(tmp_path / "a", 1), folder(tmp_path / "b", 2)
    r = graft("--model", tmp_path / "a", "--take-from", tmp_path / "b", "--share", "0.25", "--out", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert "at a share of 0.25" in r.stdout, r.stdout
    out = safetensors_np.read(str(tmp_path / "out" / "weights.safetensors"))
    for k in NAMES:
        expected = (0.75 * a[k].astype(np.float64) + 0.25 * b[k].astype(np.float64)).astype(np.float32)
        assert np.array_equal(out[k], expected), k
        assert not np.allclose(out[k], (a[k] + b[k]) / 2), k
    assert safetensors_np.metadata(str(tmp_path / "out" / "weights.safetensors")) == {"source": "folder 1"}


@pytest.mark.parametrize("share", ["0", "1.5", "-0.5"])
def test_graft_refuses_a_share_outside_the_unit_interval(tmp_path, share):
    folder(tmp_path / "a", 1)
    folder(tmp_path / "b", 2)
    r = graft("--model", tmp_path / "a", "--take-from", tmp_path / "b", "--share", share, "--out", tmp_path / "out")
    assert r.returncode == 1 and f"--share {float(share)}: expected a share in (0, 1]" in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("case", ["architecture", "prefix"])
def test_graft_refuses(tmp_path, case):
    folder(tmp_path / "a", 1)
    folder(tmp_path / "b", 2, width=8 if case == "prefix" else 16)
    prefixes = "no_such." if case == "prefix" else "enc_blocks."
    r = graft("--model", tmp_path / "a", "--take-from", tmp_path / "b", "--prefixes", prefixes, "--out",
              tmp_path / "out")
    expected = "no parameter of" if case == "prefix" else "config.json differs in enc_embed_dim"
    assert r.returncode == 1 and expected in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()


def test_weights_digest_reads_the_whole_file(tmp_path):
    """safetensors_np.sha256 (the digest the model card and the experiment reports name weights by) reads a file of
    several 1 MiB blocks to its end: it equals hashlib's digest of the whole file read at once, and one changed byte
    in the last block changes it."""
    import hashlib
    path = str(tmp_path / "weights.safetensors")
    safetensors_np.write(path, {"w": np.random.default_rng(0).standard_normal(700_000).astype(np.float32)})
    with open(path, "rb") as f:
        data = f.read()
    assert len(data) > 2 * (1 << 20)
    assert safetensors_np.sha256(path) == hashlib.sha256(data).hexdigest()
    with open(path, "r+b") as f:
        f.seek(len(data) - 1)
        f.write(bytes([data[-1] ^ 1]))
    assert safetensors_np.sha256(path) != hashlib.sha256(data).hexdigest()
