"""train/window_turns.py: the largest turn within drawn windows, against the renderer's own cameras (an orbit of the
default room turns steadily, so a longer window at a larger stride turns further); a malformed recipe is a usage
error that names what was expected."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
pytest.importorskip("torch")
import diagnose  # noqa: E402

import numpy as np  # noqa: E402

TOOL = os.environ.get("AFG_RENDER_SCENES")
pytestmark = pytest.mark.skipif(not TOOL, reason="AFG_RENDER_SCENES (the afg_render_scenes binary) is not set")
SCRIPT = os.path.join(ROOT, "train", "window_turns.py")


def test_largest_turn_of_known_rotations():
    def yaw(deg):
        a = np.radians(deg)
        m = np.eye(4)
        m[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        return m
    c2w = np.stack([yaw(10) @ yaw(d) for d in (0, 30, 75, 40)])  # relative to the first: 0, 30, 75, 40
    assert diagnose.largest_turn(c2w) == pytest.approx(75, abs=1e-6)


def test_longer_windows_turn_further(tmp_path):
    data = tmp_path / "data"
    r = subprocess.run([TOOL, "--spec", "synthetic:room,frames=64,size=64x48", "--seeds", "0:2", "--out", str(data)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "turns.md"
    r = subprocess.run([sys.executable, SCRIPT, "--recipe", f"{data}:8:1:1:window:short", "--recipe", f"{data}:16:3:3:window:long",
                        "--draws", "20", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = {line.split("|")[1].split(":")[0].strip(): [float(x) for x in line.split("|")[2:5]]
            for line in out.read_text().splitlines() if line.startswith("| short") or line.startswith("| long")}
    # the renderer's cameras over the same spans, from the seeds' own poses
    seqs = [diagnose.render(TOOL, "synthetic:room,frames=64,size=64x48", s, str(data))["camera_to_world"] for s in (0, 1)]
    most_long = max(diagnose.largest_turn(c[i:i + 46:3].astype(np.float64)) for c in seqs for i in range(64 - 45))
    assert rows["long"][2] <= most_long + 0.5  # the table rounds to whole degrees
    assert rows["long"][0] > rows["short"][0] > 0, rows


def test_malformed_recipe(tmp_path):
    r = subprocess.run([sys.executable, SCRIPT, "--recipe", "data:8:3:1", "--out", str(tmp_path / "x.md")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "expected FRAMES >= 2 and 1 <= MIN_STRIDE <= MAX_STRIDE" in r.stderr, r.stderr


def test_malformed_mode(tmp_path):
    r = subprocess.run([sys.executable, SCRIPT, "--recipe", "data:8:1:3:sometimes", "--out", str(tmp_path / "x.md")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "expected DATA:FRAMES:MIN_STRIDE:MAX_STRIDE[:window|frame[:NAME]]" in r.stderr, r.stderr
