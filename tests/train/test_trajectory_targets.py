"""train/trajectory_targets.py: ATE / path of trajectories made from the rendered cameras. The made trajectories
against index lists written out here; the held trajectory's figure against the spread of the camera centres,
computed here without the similarity fit; every figure of the table against a render made by the test; bad
arguments are usage errors that say what was expected."""

import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
import reconstruction_metrics as rm  # noqa: E402
import safetensors_np  # noqa: E402
import trajectory_targets as tt  # noqa: E402

RENDER = os.environ.get("AFG_RENDER_SCENES")
SCRIPT = os.path.join(ROOT, "train", "trajectory_targets.py")
needs_renderer = pytest.mark.skipif(not RENDER, reason="AFG_RENDER_SCENES (the renderer binary) is not set")


def arc(n, turn_deg=120.0, radius=2.0):
    """n cameras on a circle about the origin, each looking at it, over turn_deg."""
    out = np.tile(np.eye(4), (n, 1, 1))
    for i, a in enumerate(np.radians(np.linspace(0, turn_deg, n))):
        c, s = np.cos(a), np.sin(a)
        out[i, :3, :3] = [[c, 0, -s], [0, 1, 0], [s, 0, c]]
        out[i, :3, 3] = [radius * s, 0, -radius * c]
    return out


def test_made_trajectories_take_the_frames_they_name():
    c2w = np.arange(6)[:, None, None] * np.ones((6, 4, 4))  # frame i holds the value i
    assert tt.stopped_after(c2w, 3)[:, 0, 0].tolist() == [0, 1, 2, 2, 2, 2]
    assert tt.stopped_after(c2w, 6)[:, 0, 0].tolist() == [0, 1, 2, 3, 4, 5]
    assert tt.at_rate(c2w, 2)[:, 0, 0].tolist() == [0, 2, 4, 5, 5, 5]
    assert tt.at_rate(c2w, 0.5)[:, 0, 0].tolist() == [0, 0, 1, 2, 2, 2]  # round half to even: 0.5 -> 0, 1.5 -> 2


def test_the_truth_itself_scores_zero_and_the_held_camera_its_spread():
    g = arc(50)
    assert tt.ate_over_path(tt.stopped_after(g, len(g)), g) == pytest.approx(0, abs=1e-9)
    assert tt.ate_over_path(tt.at_rate(g, 1.0), g) == pytest.approx(0, abs=1e-9)
    c = g[:, :3, 3]
    spread = np.sqrt(((c - c.mean(0)) ** 2).sum(1).mean())
    path = np.linalg.norm(np.diff(c, axis=0), axis=1).sum()
    assert tt.ate_over_path(tt.stopped_after(g, 1), g) == pytest.approx(spread / path, rel=1e-9)
    # following the path further leaves less error
    assert tt.ate_over_path(tt.stopped_after(g, 40), g) < tt.ate_over_path(tt.stopped_after(g, 10), g)


@needs_renderer
def test_each_figure_is_that_of_its_own_render(tmp_path):
    frames, n = 40, 2
    out = tmp_path / "targets.md"
    r = subprocess.run([sys.executable, SCRIPT, "--render", RENDER, "--frames", str(frames), "--sequences", str(n),
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = {line.split("|")[1].strip(): [float(v) for v in line.split("|")[2:-1]]
            for line in out.read_text().splitlines() if line.startswith("| ") and not line.startswith("| trajectory")}
    gts = []
    for _, seed, suffix in rm.SEQUENCES[:n]:
        spec = f"synthetic:room,frames={frames},size={rm.W}x{rm.H}{suffix}"
        rm.run([RENDER, "--spec", spec, "--seeds", f"{seed}:{seed + 1}", "--out", str(tmp_path / str(seed))])
        gts.append(safetensors_np.read(str(tmp_path / str(seed) / f"seed_{seed:06d}.safetensors"))
                   ["camera_to_world"].astype(np.float64))
    for label, made in [("stopped after 16 frames", lambda g: g[np.minimum(np.arange(frames), 15)]),
                        ("at 0.5x the rate", lambda g: g[np.minimum(np.round(np.arange(frames) / 2).astype(int), frames - 1)]),
                        ("held at the first camera", lambda g: g[[0] * frames])]:
        own = [rm.trajectory_errors(made(g), g)[0] for g in gts]
        assert rows[label][:n] == pytest.approx(own, abs=5.1e-4), label
        assert rows[label][n] == pytest.approx(np.median(own), abs=5.1e-4), label
    assert rows["held at the first camera"][0] != rows["held at the first camera"][1]  # two sequences, not one twice


@pytest.mark.parametrize("args,message", [(["--sequences", "0"], "--sequences 0: expected 1 to"),
                                          (["--frames", "4"], "--frames 4: expected at least 5"),
                                          (["--model", "m"], "expected --afg BIN"),
                                          (["--afg", "a", "--model", "m", "--label", "a", "--label", "b"],
                                           "2 --label for 1 --model: expected one")])
def test_bad_arguments_are_usage_errors(tmp_path, args, message):
    r = subprocess.run([sys.executable, SCRIPT, "--render", "render", *args, "--out", str(tmp_path / "x.md")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and message in r.stderr, r.stderr
