"""afg.Session.query: the state's view of a camera against the golden traces of the upstream code (golden_raymap_linear,
within the parity bound), nothing written (state, the next frame's outputs), and clear errors for bad cameras."""
import os

import numpy as np
import pytest

import afg
import support

GOLDEN = os.path.join(support.DATA, "golden_raymap_linear")
BOUND = 1e-4
OUTPUTS = {"points": "out.pts3d_in_self_view", "confidence": "out.conf_self", "points_chunk": "out.pts3d_in_other_view",
           "confidence_chunk": "out.conf", "camera_pose": "out.camera_pose", "rgb": "out.rgb"}


@pytest.fixture(scope="module")
def golden():
    inputs = support.read_safetensors(os.path.join(GOLDEN, "inputs.safetensors"))
    trace = support.read_safetensors(os.path.join(GOLDEN, "trace.safetensors"))
    return afg.Model.load(GOLDEN), inputs, trace


def frames(inputs):
    return [inputs[k] for k in sorted(inputs) if k.endswith(".img")]


def queries(inputs):
    return sorted({k.split(".")[0] for k in inputs if k.startswith("query")})


def test_query_matches_upstream(golden):
    model, inputs, trace = golden
    s = afg.Session(model, "cut3r")
    n = 0
    for t, img in enumerate(frames(inputs)):
        s.step_normalized(img)
        for q in queries(inputs):
            if int(inputs[f"{q}.after_frame"][0]) != t:
                continue
            r = s.query(inputs[f"{q}.camera_to_first"], inputs["camera.intrinsics"])
            for key, name in OUTPUTS.items():
                ref = trace[f"{q}.{name}"]
                err = np.abs(r[key].astype(np.float64) - ref).max()
                assert err <= BOUND * max(1.0, np.abs(ref).max()), f"{q} {key}: max|diff| {err:.3g}"
                n += 1
            assert np.array_equal(r["depth"], r["points"][..., 2])
    assert n == 7 * len(OUTPUTS)


def test_query_writes_nothing(golden):
    """The same frames with and without queries between: the same state and outputs, byte for byte."""
    model, inputs, _ = golden
    plain, probed = afg.Session(model, "afg-pose"), afg.Session(model, "afg-pose")
    cam, K = inputs["query003.camera_to_first"], inputs["camera.intrinsics"]
    for img in frames(inputs):
        a = plain.step_normalized(img)
        before = probed.state
        q1 = probed.query(cam, K, height=24, width=40)  # the first time round: before any frame (initial state)
        q2 = probed.query(np.eye(4), K, height=16, width=32)  # another size
        assert q2["points"].shape == (16, 32, 3)
        assert np.array_equal(probed.state, before)
        assert np.array_equal(probed.query(cam, K, height=24, width=40)["points_chunk"], q1["points_chunk"])
        b = probed.step_normalized(img)
        for key in ("points_chunk", "camera_pose", "gate"):
            assert np.array_equal(a[key], b[key]), key
        assert a["alpha"] == b["alpha"]
    assert np.array_equal(plain.state, probed.state)


def test_query_errors(golden):
    model, inputs, _ = golden
    s = afg.Session(model, "cut3r")
    K = inputs["camera.intrinsics"]
    with pytest.raises(ValueError, match="no frame has set a size"):
        s.query(np.eye(4), K)
    s.step_normalized(frames(inputs)[0])
    bad = K.copy()
    bad[0, 0] = -1
    with pytest.raises(afg.ModelError, match="positive focal length fx"):
        s.query(np.eye(4), bad)
    scaled = np.eye(4)
    scaled[:3, :3] *= 2
    with pytest.raises(afg.ModelError, match="expected a rotation"):
        s.query(scaled, K)
    with pytest.raises(afg.ModelError, match="multiples of the patch size 8"):
        s.query(np.eye(4), K, height=20, width=40)
    with pytest.raises(afg.ShapeError, match="camera_to_world"):
        s.query(np.eye(3), K)


def test_cli_query(tmp_path):
    """`afg query` renders the cameras after the chosen frames: depth PNG + .npy + .ply per query, queries.csv."""
    cli = os.environ.get("AFG_CLI")
    if not cli:
        pytest.skip("AFG_CLI not set (the afg tool is not built)")
    import subprocess
    out = tmp_path / "q"
    r = subprocess.run([cli, "query", "--model", GOLDEN, "--input", "synthetic:room,frames=6,size=48x32", "--size", "48",
                        "--rule", "afg-pose", "--camera", "first", "--camera", "gt:1", "--every", "3", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = (out / "queries.csv").read_text().splitlines()
    assert rows[0] == "frame,camera,file,depth_median,conf_mean"
    assert [tuple(x.split(",")[:2]) for x in rows[1:]] == [("2", "first"), ("2", "gt1"), ("5", "first"), ("5", "gt1")]
    for x in rows[1:]:
        f = out / x.split(",")[2]
        assert f.exists() and f.with_suffix(".ply").exists()
        assert np.load(f.with_suffix(".npy")).shape == (32, 48)
    bad = subprocess.run([cli, "query", "--model", GOLDEN, "--input", "synthetic:room,frames=2,size=48x32", "--size", "48",
                          "--camera", "side", "--every", "1", "--out", str(tmp_path / "b")], capture_output=True, text=True)
    assert bad.returncode == 2 and "expected first, frame:N, gt:N or pose:" in bad.stderr
