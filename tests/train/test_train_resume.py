"""train/train.py end to end on rendered sequences: a run interrupted and resumed from OUT/last.pth ends with the very
weights of an uninterrupted run (seeded batches, saved optimiser state), and its exported model folder loads."""

import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
torch = pytest.importorskip("torch")
import cut3r_torch  # noqa: E402

TOOL = os.environ.get("AFG_RENDER_SCENES")
pytestmark = pytest.mark.skipif(not TOOL, reason="AFG_RENDER_SCENES (the afg_render_scenes binary) is not set")


def train(data, out, *extra):
    cmd = [sys.executable, os.path.join(ROOT, "train", "train.py"), "--data", str(data), "--out", str(out),
           "--preset", "tiny", "--steps", "4", "--batch", "1", "--frames", "3", "--threads", "1", "--warmup", "2",
           "--log-every", "1", "--save-every", "2", *extra]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_resume_matches_uninterrupted(tmp_path):
    data = tmp_path / "data"
    r = subprocess.run([TOOL, "--spec", "synthetic:room,frames=8,size=64x48", "--seeds", "0:2", "--out", str(data)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    full = train(data, tmp_path / "full")
    assert "steps/s" in full and "wrote" in full
    part = train(data, tmp_path / "resumed", "--stop-after", "2", "--no-export")
    assert "stopped at step 2" in part and not os.path.exists(tmp_path / "resumed" / "model.pth")
    rest = train(data, tmp_path / "resumed")
    assert "resumed" in rest and "at step 2" in rest
    a = torch.load(tmp_path / "full" / "last.pth")["model"]
    b = torch.load(tmp_path / "resumed" / "last.pth")["model"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    init = cut3r_torch.CUT3R(torch.load(tmp_path / "full" / "last.pth")["config"]).state_dict()
    assert any(not torch.equal(a[k], init[k]) for k in a), "training changed no weight"
    losses = [float(line.split("loss")[1].split()[0]) for line in full.splitlines() if line.startswith("step")]
    assert len(losses) == 4 and all(np.isfinite(losses))
    assert (tmp_path / "full" / "loss.svg").read_text().startswith("<svg")
    model = cut3r_torch.CUT3R.from_folder(str(tmp_path / "full" / "model"))
    for k, v in model.state_dict().items():
        assert torch.equal(v, a[k]), k
