"""train.py's targets and loss: the pose encoding inverts the model's own pose convention (pose_to_matrix), and the
loss is zero exactly for a prediction equal to the ground truth up to one global scale (CUT3R's normalisation), and
positive otherwise."""

import math
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
torch = pytest.importorskip("torch")
import cut3r_torch  # noqa: E402
import train  # noqa: E402


def rotation(rng):
    q = rng.standard_normal(4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def window(rng, T=3, H=8, W=12):
    c2w = np.stack([np.eye(4)] * T)
    for t in range(T):
        c2w[t, :3, :3], c2w[t, :3, 3] = rotation(rng), rng.standard_normal(3)
    depth = rng.uniform(1, 4, (T, H, W)).astype(np.float32)
    depth[:, 0, 0] = 0  # an invalid pixel
    frames = rng.integers(0, 256, (T, H, W, 3), dtype=np.uint8)
    return frames, depth, c2w.astype(np.float32), np.array([10.0, 10.0, W / 2, H / 2], np.float32)


def test_pose_encoding_inverts_pose_to_matrix():
    rng = np.random.default_rng(1)
    for _ in range(50):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = rotation(rng), rng.standard_normal(3)
        e = train.pose_encoding(T)
        assert e[3] >= 0
        back = cut3r_torch.pose_to_matrix(torch.tensor(e[None]))[0].numpy()
        assert np.abs(back - T).max() < 1e-9


def test_loss_zero_at_the_truth_up_to_scale():
    rng = np.random.default_rng(2)
    img, gs, gc, valid, pg = train.collate([window(rng), window(rng)])
    assert not valid[:, :, 0, 0].any() and valid.float().mean() > 0.9
    # the cross-view target of frame 0 is its self view, and its pose is the identity
    assert torch.allclose(gc[:, 0], gs[:, 0], atol=1e-5)
    assert torch.allclose(pg[:, 0], torch.tensor([0, 0, 0, 1, 0, 0, 0.0]), atol=1e-6)
    ones = torch.ones(valid.shape)
    for scale in (1.0, 2.5):
        pred = {"pts3d_in_self_view": gs * scale, "pts3d_in_other_view": gc * scale, "conf_self": ones, "conf": ones,
                "camera_pose": torch.cat([pg[..., :3] * scale, pg[..., 3:]], -1), "rgb": img.permute(0, 1, 3, 4, 2)}
        total, parts = train.criterion(pred, img, gs, gc, valid, pg)
        assert abs(parts["loss"]) < 1e-5, (scale, parts)
    bad = dict(pred, camera_pose=torch.cat([pg[..., :3], -pg[..., 4:5], pg[..., 3:4], pg[..., 5:]], -1))  # w, x swapped
    assert train.criterion(bad, img, gs, gc, valid, pg)[1]["pose"] > 0.1
    bad = dict(pred, pts3d_in_other_view=gs)  # every frame in its own camera instead of the first one's
    assert train.criterion(bad, img, gs, gc, valid, pg)[1]["cross"] > 0.1
    low = dict(pred, conf_self=ones * math.e, conf=ones * math.e)  # confidence term: -alpha log c at the truth
    assert train.criterion(low, img, gs, gc, valid, pg)[1]["conf"] == pytest.approx(-0.2 * 2, abs=1e-5)


def quaternion(R):
    return torch.tensor(train.pose_encoding(np.block([[R, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))[3:])


def yaw(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def test_relative_rotations_are_the_turn_between_cameras():
    # cameras turning 2 degrees a frame about y, from an arbitrary first orientation: every rotation 3 frames apart is
    # a 6-degree yaw in the earlier camera's frame, as a matrix product written out here
    start = rotation(np.random.default_rng(3))
    q = torch.stack([quaternion(start @ yaw(2.0 * t)) for t in range(10)])[None]
    rel = train.relative_rotations(q, 3)
    assert rel.shape == (1, 7, 4)
    assert torch.allclose(rel, quaternion(yaw(6.0)).expand(1, 7, 4), atol=1e-12)


def test_relative_rotation_loss_sees_the_rate_not_the_offset():
    rng = np.random.default_rng(4)
    T = 12
    gt = torch.stack([quaternion(yaw(3.0 * t)) for t in range(T)])[None]
    pg = torch.cat([torch.zeros(1, T, 3, dtype=gt.dtype), gt], -1)
    offset = rotation(rng)  # every camera off by one rotation of the world: the absolute pose loss sees it, this not
    off = torch.stack([quaternion(offset @ yaw(3.0 * t)) for t in range(T)])[None]
    fast = torch.stack([quaternion(yaw(4.5 * t)) for t in range(T)])[None]  # the right start, 1.5x the rate
    img, gs, gc, valid, _ = train.collate([window(rng, T)])
    ones = torch.ones(valid.shape)
    base = {"pts3d_in_self_view": gs, "pts3d_in_other_view": gc, "conf_self": ones, "conf": ones,
            "rgb": img.permute(0, 1, 3, 4, 2)}
    loss = lambda q: train.criterion(dict(base, camera_pose=torch.cat([pg[..., :3], q], -1).float()), img, gs, gc,  # noqa: E731
                                     valid, pg.float(), relative=(10.0, 4))[1]
    assert loss(gt)["relative"] < 1e-6
    assert loss(off)["relative"] < 1e-6 and loss(off)["pose"] > 0.1
    # 4 frames of 1.5 degrees too much a frame: |q_err| = sin(3 deg) in every pair
    assert loss(fast)["relative"] == pytest.approx(2 * math.sin(math.radians(6.0) / 4), rel=1e-3)
    assert loss(fast)["loss"] == pytest.approx(loss(gt)["loss"] + (loss(fast)["pose"] - loss(gt)["pose"])
                                               + 10.0 * loss(fast)["relative"], rel=1e-5)
    assert "relative" not in train.criterion(dict(base, camera_pose=pg.float()), img, gs, gc, valid, pg.float())[1]
