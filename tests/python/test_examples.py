"""The Python examples run end to end (smoke tests on small inputs)."""
import os
import subprocess
import sys

import numpy as np
import pytest

import afg

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "..", "examples", "python")


def run(script, *args):
    return subprocess.run([sys.executable, os.path.join(EXAMPLES, script), *args], check=True, capture_output=True,
                          text=True).stdout


def test_torch_recurrent():
    pytest.importorskip("torch", reason="PyTorch is not installed (Debian python3-torch)")
    out = run("torch_recurrent.py", "--frames", "6").splitlines()
    assert len(out) == 6 and "(bypass)" in out[0]
    alphas = [float(line.split()[3]) for line in out]
    assert alphas[0] == 1.0 and all(0 < a < 1 for a in alphas[1:])
    assert alphas[3] < min(alphas[1:3] + alphas[4:]) or alphas[3] > max(alphas[1:3] + alphas[4:])  # the cut stands out


def test_reference_folder(tmp_path):
    rng = np.random.default_rng(2)
    for i in range(3):
        afg.write_png(str(tmp_path / f"frame{i}.png"), rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    out = run("reference_folder.py", str(tmp_path), "--random", "tiny", "--size", "64").splitlines()
    assert len(out) == 4 and out[-1].startswith("3 frames")


def test_cut3r_torch_afg(tmp_path):
    """The PyTorch CUT3R port gated by afg in place agrees with the C++ reference model under the same rule."""
    pytest.importorskip("torch", reason="PyTorch is not installed (Debian python3-torch)")
    rng = np.random.default_rng(4)
    base = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    for i in range(5):  # a drifting texture with a repeated frame
        frame = np.roll(base, 3 * min(i, 3), axis=1)
        afg.write_png(str(tmp_path / f"frame{i}.png"), frame)
    out = run("cut3r_torch_afg.py", str(tmp_path), "--rule", "afg-pose").splitlines()
    assert len(out) == 6 and "(bypass)" in out[0]
    alphas = [float(line.split()[4]) for line in out[:5]]
    assert alphas[0] == 1.0 and all(0 < a < 1 for a in alphas[1:])
    words = out[-1].split()
    assert float(words[5].rstrip(",")) < 1e-4 and float(words[-1]) < 1e-4, out[-1]
