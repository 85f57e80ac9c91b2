"""afg.Model / afg.Session: the session's outputs equal `afg trace` on the golden inputs bit for bit and the PyTorch
golden traces within the parity bound; uint8 images preprocessed as `afg run`; reset; threads over one model."""
import os
import subprocess
import threading

import numpy as np
import pytest

import afg
import support

GOLDEN = os.path.join(support.DATA, "golden_linear")
RULES = {"cut3r": "cut3r", "ttt3r": "ttt3r", "afg-pose": "afg-pose", "fixed-0.3": "fixed:0.3"}
# the trace's tensor per session output
OUTPUTS = {"points": "out.pts3d_in_self_view", "confidence": "out.conf_self", "points_chunk": "out.pts3d_in_other_view",
           "confidence_chunk": "out.conf", "camera_pose": "out.camera_pose", "rgb": "out.rgb", "gate": "gate",
           "beta": "beta"}


@pytest.fixture(scope="module")
def model():
    return afg.Model.load(GOLDEN)


@pytest.fixture(scope="module")
def inputs():
    t = support.read_safetensors(os.path.join(GOLDEN, "inputs.safetensors"))
    return [t[k] for k in sorted(t) if k.endswith(".img")]


def stream(model, rule, frames):
    session = afg.Session(model, rule)
    out = []
    for img in frames:
        r = session.step_normalized(img)
        r["state"] = session.state
        out.append(r)
    return out


@pytest.mark.parametrize("tag", sorted(RULES))
def test_session_equals_afg_trace(model, inputs, tag, tmp_path):
    cli = support.tool("AFG_CLI")
    trace_file = tmp_path / "trace.safetensors"
    subprocess.run([cli, "trace", "--model", GOLDEN, "--inputs", os.path.join(GOLDEN, "inputs.safetensors"), "--rule",
                    RULES[tag], "--out", str(trace_file)], check=True, capture_output=True)
    trace = support.read_safetensors(trace_file)
    golden = support.read_safetensors(os.path.join(GOLDEN, f"trace_{tag}.safetensors"))
    for t, r in enumerate(stream(model, RULES[tag], inputs)):
        pre = f"frame{t:03d}."
        for key, name in {**OUTPUTS, "state": "state_after"}.items():
            np.testing.assert_array_equal(r[key], trace[pre + name], err_msg=f"{pre}{name} vs afg trace")
            if pre + name not in golden:  # the golden traces of most rules omit the per-pixel maps
                continue
            gold = golden[pre + name]
            bound = 1e-4 * max(1.0, float(np.max(np.abs(gold))))
            assert np.max(np.abs(r[key] - gold)) <= bound, f"{pre}{name} vs the PyTorch golden trace"
        assert np.float32(r["alpha"]) == trace[pre + "alpha"][0]
        np.testing.assert_array_equal(r["depth"], r["points"][..., 2])
        assert r["frame"] == t and r["bypass"] == (t == 0) and r["report"].frame == t


def test_uint8_image_is_preprocessed_like_afg_run(model):
    # 40 x 24 at size 40: no resampling, centre crop 32 x 16 (multiples of 16, reference/eval/image.hpp)
    rng = np.random.default_rng(5)
    img = rng.integers(0, 256, (24, 40, 3), dtype=np.uint8)
    got = afg.Session(model, "ttt3r", size=40).step(img)
    crop = img[4:20, 4:36]
    np.testing.assert_array_equal(got["image"], crop)
    chw = np.ascontiguousarray(((crop.astype(np.float32) / 255 - 0.5) / 0.5).transpose(2, 0, 1))
    ref = afg.Session(model, "ttt3r", size=40).step_normalized(chw)
    assert got["points"].shape == (16, 32, 3) and got["confidence"].shape == (16, 32)
    for key in ("points", "confidence", "camera_pose"):
        np.testing.assert_allclose(got[key], ref[key], rtol=1e-4, atol=1e-5)
    assert got["camera_to_world"].shape == (4, 4)
    try:
        import torch
    except ImportError:
        return
    from_tensor = afg.Session(model, "ttt3r", size=40).step(torch.from_numpy(img))  # a uint8 CPU tensor converts
    np.testing.assert_array_equal(from_tensor["points"], got["points"])


def test_reset_starts_a_new_chunk(model, inputs):
    session = afg.Session(model, "ttt3r")
    first = session.step_normalized(inputs[0])
    session.step_normalized(inputs[1])
    session.reset()
    again = session.step_normalized(inputs[0])
    assert again["bypass"] and again["chunk"] == 1
    np.testing.assert_array_equal(again["points"], first["points"])
    np.testing.assert_array_equal(session.state, stream(model, "ttt3r", inputs[:1])[0]["state"])


def test_chunk_outputs_after_a_reset_are_in_the_chunk_frame(model, inputs):
    # After a reset, points_chunk / confidence_chunk are those of a fresh session on the chunk's frames (the frame of
    # the chunk's first camera), while camera_to_world chains onto the previous chunk.
    assert len(inputs) >= 4
    chained = afg.Session(model, "ttt3r", reset_interval=2, reset_overlap=False)
    out = [chained.step_normalized(img) for img in inputs[:4]]
    fresh = afg.Session(model, "ttt3r")
    alone = [fresh.step_normalized(img) for img in inputs[2:4]]
    for r, a in zip(out[2:], alone):
        assert r["chunk"] == 1 and a["chunk"] == 0
        assert "points_world" not in r and "confidence_world" not in r
        np.testing.assert_array_equal(r["points_chunk"], a["points_chunk"])
        np.testing.assert_array_equal(r["confidence_chunk"], a["confidence_chunk"])
        np.testing.assert_array_equal(r["camera_pose"], a["camera_pose"])  # the pose within the chunk
        # the world pose is the previous chunk's last pose times the pose within the chunk: not the fresh one's
        np.testing.assert_allclose(r["camera_to_world"], out[1]["camera_to_world"] @ a["camera_to_world"],
                                   rtol=1e-5, atol=1e-6)
        assert np.max(np.abs(r["camera_to_world"] - a["camera_to_world"])) > 1e-3


def test_sessions_in_threads_over_one_model(model, inputs):
    alone = stream(model, "afg-pose", inputs)[-1]
    results = [None] * 3

    def run(i):
        results[i] = stream(model, "afg-pose", inputs)[-1]

    threads = [threading.Thread(target=run, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        np.testing.assert_array_equal(r["points"], alone["points"])
        np.testing.assert_array_equal(r["state"], alone["state"])


def test_random_model_runs():
    model = afg.Model.random("tiny", 1)
    r = afg.Session(model, afg.Rule("afg-img"), size=64).step(np.full((48, 64, 3), 128, np.uint8))
    assert np.all(np.isfinite(r["points"])) and r["report"].bypass
