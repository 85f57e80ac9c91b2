"""The shipped model's outputs depend on its state S and hold over long sequences (the bounds a model that exercises
the gates must meet): `afg run` with `fixed:0` (S never written after frame 0) against `ttt3r`, and the trained model
against a random-weight model of the same size at 120 and 500 frames, on held-out sequences, measured with
train/reconstruction_metrics.py."""

import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
from reconstruction_metrics import SEQUENCES, H, W, evaluate, random_model_folder  # noqa: E402

AFG = os.environ.get("AFG_CLI")
RENDER = os.environ.get("AFG_RENDER_SCENES")
MODEL = os.environ.get("AFG_TRAINED_MODEL", os.path.join(ROOT, "models", "cut3r-small"))
pytestmark = pytest.mark.skipif(not (AFG and RENDER), reason="AFG_CLI and AFG_RENDER_SCENES (the binaries) are not set")


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("state")


@pytest.fixture(scope="module")
def random_model(tmp):
    pytest.importorskip("torch")
    return random_model_folder(str(tmp), "small", 0, (H, W))


# The state carries what the model knows of earlier frames (train/diagnose.py's table in the model card): on the
# sequences below, a run whose state is never written after frame 0 (`fixed:0`) is clearly worse than ttt3r, and the
# model holds over long sequences where a random-weight model of the same size does not.
LONG = SEQUENCES[:5]       # the unseen seeds of the five training families
STATE_FRAMES = 120
STATE_ATE_RATIO = 1.5      # median ATE(fixed:0) / ATE(ttt3r) at least this
STATE_POINTS_RATIO = 1.2   # median world-point accuracy(fixed:0) / accuracy(ttt3r) at least this
LONG_ATE_VS_RANDOM = 0.3   # 120 frames: median ATE at most this fraction of the random model's
LONGER_FRAMES = 500
LONGER_ATE_VS_RANDOM = 0.7  # 500 frames: median ATE at most this fraction of the random model's


def _median(tmp, model, rule, frames, key, seqs=LONG):
    return float(np.median([evaluate(AFG, RENDER, model, suffix, seed, tmp, rule=rule, frames=frames)[key]
                            for _, seed, suffix in seqs]))


# The shipped model reads its state and holds over 120 frames, not yet over 500 (models/cut3r-small/README.md, "What
# the state carries": ATE / path 0.25x the random model's at 120 frames, 0.83x at 500). Strict: a model that meets
# the bound turns this into a failure, so that the mark goes when the bound becomes the model's own.
NOT_YET = pytest.mark.xfail(strict=True, reason="the shipped model does not hold over 500 frames")


def test_outputs_depend_on_the_state(tmp):
    ratio = [evaluate(AFG, RENDER, MODEL, suffix, seed, tmp, rule="fixed:0", frames=STATE_FRAMES)["ate_over_path"] /
             evaluate(AFG, RENDER, MODEL, suffix, seed, tmp, rule="ttt3r", frames=STATE_FRAMES)["ate_over_path"]
             for _, seed, suffix in LONG]
    print(f"\nATE(fixed:0) / ATE(ttt3r) at {STATE_FRAMES} frames: {np.round(ratio, 3)}")
    assert np.median(ratio) >= STATE_ATE_RATIO


# points.ply's accuracy (each predicted point to the nearest ground-truth surface) forgives a misplaced point that lands
# near another surface, so it moves less than train/diagnose.py's per-pixel world-point error (measured on the shipped
# model at 120 frames: 1.21x with S never written).
def test_world_points_depend_on_the_state(tmp):
    points = _median(tmp, MODEL, "fixed:0", STATE_FRAMES, "accuracy") / _median(tmp, MODEL, "ttt3r", STATE_FRAMES,
                                                                             "accuracy")
    print(f"\npoints accuracy, fixed:0 / ttt3r at {STATE_FRAMES} frames: {points:.3f}")
    assert points >= STATE_POINTS_RATIO


@pytest.mark.parametrize("frames,bound", [(STATE_FRAMES, LONG_ATE_VS_RANDOM),
                                          pytest.param(LONGER_FRAMES, LONGER_ATE_VS_RANDOM, marks=NOT_YET)])
def test_the_model_holds_over_long_sequences(tmp, random_model, frames, bound):
    seqs = LONG if frames <= STATE_FRAMES else LONG[:3]  # 500 frames: three sequences
    mine = _median(tmp, MODEL, "ttt3r", frames, "ate_over_path", seqs)
    rand = _median(tmp, random_model, "ttt3r", frames, "ate_over_path", seqs)
    print(f"\n{frames} frames, median ATE / path: trained {mine:.4g}, random {rand:.4g} ({mine / rand:.3f})")
    assert mine <= bound * rand
