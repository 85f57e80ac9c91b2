"""afg_render_scenes (tools/render_scenes.cpp): the files hold what train/ reads, and the geometry is consistent: the
depth of frame 0, lifted with the intrinsics and moved by the camera-to-world poses, lands on the depth the renderer
gives frame k (a pose stored inverted, transposed or in another axis convention fails this)."""

import os
import subprocess

import numpy as np
import pytest

import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
import safetensors_np  # noqa: E402

TOOL = os.environ.get("AFG_RENDER_SCENES")
pytestmark = pytest.mark.skipif(not TOOL, reason="AFG_RENDER_SCENES (the afg_render_scenes binary) is not set")
SPEC = "synthetic:room,frames=12,size=64x48,static=6:8"


def render(tmp_path, spec=SPEC, seeds="3:5"):
    r = subprocess.run([TOOL, "--spec", spec, "--seeds", seeds, "--out", str(tmp_path)], capture_output=True, text=True)
    return r


def test_layout_and_determinism(tmp_path):
    assert render(tmp_path / "a").returncode == 0
    assert render(tmp_path / "b").returncode == 0
    names = sorted(os.listdir(tmp_path / "a"))
    assert names == ["seed_000003.safetensors", "seed_000004.safetensors"]
    for n in names:
        assert (tmp_path / "a" / n).read_bytes() == (tmp_path / "b" / n).read_bytes()
    s = safetensors_np.read(str(tmp_path / "a" / names[0]))
    assert s["frames"].dtype == np.uint8 and s["frames"].shape == (12, 48, 64, 3)
    assert s["depth"].dtype == np.float32 and s["depth"].shape == (12, 48, 64)
    assert s["camera_to_world"].shape == (12, 4, 4) and s["intrinsics"].shape == (4,)
    assert (s["depth"] > 0).mean() > 0.99  # a closed room: every ray hits something
    other = safetensors_np.read(str(tmp_path / "a" / names[1]))
    assert not np.array_equal(s["frames"], other["frames"]), "two seeds rendered the same sequence"
    for T in s["camera_to_world"].astype(np.float64):
        R = T[:3, :3]
        assert np.abs(R @ R.T - np.eye(3)).max() < 1e-5 and abs(np.linalg.det(R) - 1) < 1e-5
        assert np.array_equal(T[3], [0, 0, 0, 1])
    # static=6:8 repeats frame 5 exactly
    for t in (6, 7):
        assert np.array_equal(s["frames"][t], s["frames"][5]) and np.array_equal(s["camera_to_world"][t], s["camera_to_world"][5])
    assert not np.array_equal(s["frames"][8], s["frames"][5])


def test_depth_and_poses_agree_across_frames(tmp_path):
    assert render(tmp_path, "synthetic:room,frames=20,size=96x72", "7:8").returncode == 0
    s = safetensors_np.read(str(tmp_path / "seed_000007.safetensors"))
    fx, fy, cx, cy = (float(v) for v in s["intrinsics"])
    H, W = s["depth"].shape[1:]
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    z0 = s["depth"][0].astype(np.float64)
    X0 = np.stack([(u - cx) / fx * z0, (v - cy) / fy * z0, z0], -1).reshape(-1, 3)
    T = s["camera_to_world"].astype(np.float64)
    for k in (4, 10, 19):
        rel = np.linalg.inv(T[k]) @ T[0]  # camera 0 -> camera k
        Xk = X0 @ rel[:3, :3].T + rel[:3, 3]
        front = Xk[:, 2] > 0.1
        px, py = Xk[front, 0] / Xk[front, 2] * fx + cx, Xk[front, 1] / Xk[front, 2] * fy + cy
        inside = (px >= 0) & (px < W) & (py >= 0) & (py < H)
        assert inside.mean() > 0.3, f"frame {k}: only {inside.mean():.2f} of frame 0 projects inside"
        zk = s["depth"][k][py[inside].astype(int), px[inside].astype(int)]
        rel_err = np.abs(zk - Xk[front][inside, 2]) / Xk[front][inside, 2]
        # nearest-pixel lookup and occlusions leave a tail; the bulk must agree to a fraction of a percent
        assert np.median(rel_err) < 0.01, f"frame {k}: median relative depth error {np.median(rel_err):.3f}"
        # the same test with the pose inverted fails: the check has teeth
        bad = np.linalg.inv(T[0]) @ T[k]
        Xb = X0 @ bad[:3, :3].T + bad[:3, 3]
        fb = Xb[:, 2] > 0.1
        bx, by = Xb[fb, 0] / Xb[fb, 2] * fx + cx, Xb[fb, 1] / Xb[fb, 2] * fy + cy
        ib = (bx >= 0) & (bx < W) & (by >= 0) & (by < H)
        if ib.sum() > 0:
            zb = s["depth"][k][by[ib].astype(int), bx[ib].astype(int)]
            assert np.median(np.abs(zb - Xb[fb][ib, 2]) / Xb[fb][ib, 2]) > 0.01


def test_bad_input_is_reported(tmp_path):
    r = render(tmp_path, "synthetic:hall")
    assert r.returncode == 1 and "unknown scene 'hall'" in r.stderr
    r = render(tmp_path, SPEC, "5:2")
    assert r.returncode == 2 and "--seeds" in r.stderr
