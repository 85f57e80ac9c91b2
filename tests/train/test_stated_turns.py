"""train/stated_turns.py: the turn a model states against the cameras' own, on the reconstruction tests' sequences.
Each figure of its table is checked against an `afg run` and a render made here, sequence by sequence (a run read for
the wrong sequence, or the two columns swapped, fails); the correlation against lists of known r; bad arguments are
usage errors that say what was expected."""

import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
import diagnose  # noqa: E402
import reconstruction_metrics as rm  # noqa: E402
import stated_turns  # noqa: E402

AFG = os.environ.get("AFG_CLI")
RENDER = os.environ.get("AFG_RENDER_SCENES")
MODEL = os.path.join(ROOT, "models", "cut3r-small")
SCRIPT = os.path.join(ROOT, "train", "stated_turns.py")
needs_binaries = pytest.mark.skipif(not (AFG and RENDER), reason="AFG_CLI and AFG_RENDER_SCENES (the binaries) are not set")


def test_correlation_of_known_lists():
    assert stated_turns.correlation([1, 2, 3], [2, 4, 6]) == pytest.approx(1)
    assert stated_turns.correlation([1, 2, 3], [3, 2, 1]) == pytest.approx(-1)
    assert stated_turns.correlation([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)
    assert stated_turns.correlation([5, 5, 5], [1, 2, 3]) is None
    # turns that differ by no more than `alike` are alike: no r (every camera turns 180° over 500 frames)
    assert stated_turns.correlation([1, 2, 3], [179.8, 179.9, 179.85], alike=1.0) is None
    assert stated_turns.correlation([1, 2, 3], [10, 12, 14], alike=1.0) == pytest.approx(1)


@needs_binaries
def test_each_figure_is_that_of_its_own_run_and_render(tmp_path):
    frames, n = 12, 3  # the third family pauses over frames 6-11
    out = tmp_path / "turns.md"
    r = subprocess.run([sys.executable, SCRIPT, "--afg", AFG, "--render", RENDER, "--model", MODEL, "--frames",
                        str(frames), "--sequences", str(n), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in out.read_text().splitlines()
            if line.startswith("| ") and not line.startswith("| model")}
    true, stated = ([float(v) for v in rows[k][:n]] for k in ("the cameras (truth)", MODEL))
    for i, (_, seed, suffix) in enumerate(rm.SEQUENCES[:n]):
        spec = f"synthetic:room,frames={frames},size={rm.W}x{rm.H}{suffix}"
        c2w = diagnose.render(RENDER, spec, seed, str(tmp_path / f"gt{seed}"))["camera_to_world"]
        run = tmp_path / f"run{seed}"
        subprocess.run([AFG, "run", "--model", MODEL, "--input", f"{spec},seed={seed}", "--rule", "cut3r", "--threads", "1", "--quiet",
                        "--out", str(run)], check=True, capture_output=True)
        own = diagnose.largest_turn(rm.tum_to_c2w(np.loadtxt(run / "trajectory.txt")))
        assert true[i] == pytest.approx(diagnose.largest_turn(c2w.astype(np.float64)), abs=0.051), seed
        assert stated[i] == pytest.approx(own, abs=0.051), seed
    assert len(set(true)) == n  # three cameras that turn differently: a column read from one sequence would not be
    # r comes from the unrounded turns; the one of the table's rounded ones is within 0.02 of it
    assert float(rows[MODEL][n]) == pytest.approx(stated_turns.correlation(stated, true), abs=0.02)


@pytest.mark.parametrize("args,message", [(["--sequences", "0"], "--sequences 0: expected 1 to"),
                                          (["--frames", "1"], "--frames 1: expected at least 2"),
                                          (["--label", "a", "--label", "b"], "2 --label for 1 --model: expected one")])
def test_bad_arguments_are_usage_errors(tmp_path, args, message):
    r = subprocess.run([sys.executable, SCRIPT, "--afg", "afg", "--render", "render", "--model", MODEL, *args,
                        "--out", str(tmp_path / "x.md")], capture_output=True, text=True)
    assert r.returncode == 2 and message in r.stderr, r.stderr
