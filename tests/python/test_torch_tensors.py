"""afg.Rule on torch CPU tensors: bit for bit the C++ library's update, in place (same data_ptr), refusals, on both
ways a tensor is read (the companion _afg_torch and DLPack); CUDA tensors where a GPU is present."""
import os

import numpy as np
import pytest

import afg
import support

torch = pytest.importorskip("torch", reason="PyTorch is not installed (Debian python3-torch)")

DTYPES = [np.float32, np.float64]


def _paths():
    """The tensor paths this build has: DLPack always, the bridge where _afg_torch is built and loads here."""
    have_bridge = afg._torch_tensor_path() == "bridge"
    return ["bridge", "dlpack"] if have_bridge else ["dlpack"]


@pytest.fixture(params=_paths())
def tensor_path(request):
    """Runs the test with torch tensors read the given way, then restores the module's setting."""
    previous = afg._set_torch_bridge(request.param == "bridge")
    assert afg._torch_tensor_path() == request.param
    yield request.param
    afg._set_torch_bridge(previous)


def test_the_bridge_is_loaded_where_the_build_made_it():
    if os.environ.get("AFG_EXPECT_TORCH_BRIDGE") != "1":
        pytest.skip("this build has no _afg_torch (libtorch-dev not found)")
    assert afg._torch_tensor_path() == "bridge"


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda t: np.dtype(t).name)
@pytest.mark.parametrize("spec", ["ttt3r", "afg-pose:tau=1.25,T=0.5", "or(img,pose)"])
def test_update_equals_cpp_bitwise(spec, dtype, tensor_path):
    S0, frames = support.make_frames(dtype)
    expected = support.cpp_update(spec, dtype, S0, frames)
    S = torch.from_numpy(S0.copy())
    ptr = S.data_ptr()
    got = support.py_update(afg, spec, dtype, S, frames, wrap=torch.from_numpy, to_numpy=lambda t: t.numpy())
    assert S.data_ptr() == ptr
    for t, ((S_py, rep, _, _), (S_cpp, ref)) in enumerate(zip(got, expected)):
        assert S_py.tobytes() == S_cpp.tobytes(), f"frame {t}: S differs from the C++ call"
        assert rep.alpha == ref[0] and rep.update_norm == ref[3]


def test_update_in_place_on_a_tensor_made_by_torch(tensor_path):
    N, d = 8, 6
    S = torch.zeros(N, d)
    S_hat = torch.arange(N * d, dtype=torch.float32).reshape(N, d)
    ptr = S.data_ptr()
    rule = afg.Rule("cut3r")
    report = rule.update(rule.make_state(afg.GateShape(tokens=N, channels=d)), S, S_hat)
    assert report.bypass and S.data_ptr() == ptr
    assert torch.equal(S, S_hat)


def test_a_view_with_a_storage_offset_writes_its_own_rows(tensor_path):
    N, d = 8, 6
    base = torch.zeros(N + 2, d)
    S = base[1 : N + 1]  # contiguous rows 1..N of a larger storage
    S_hat = torch.arange(N * d, dtype=torch.float32).reshape(N, d) + 1
    rule = afg.Rule("cut3r")
    rule.update(rule.make_state(afg.GateShape(tokens=N, channels=d)), S, S_hat)
    assert torch.equal(base[1 : N + 1], S_hat)
    assert torch.count_nonzero(base[0]) == 0 and torch.count_nonzero(base[N + 1]) == 0


def test_refusals_on_tensors(tensor_path):
    N, d = 8, 6
    rule = afg.Rule("alpha-only:fixed:0.5")
    state = rule.make_state(afg.GateShape(tokens=N, channels=d))
    S_hat = torch.ones(N, d)
    wide = torch.zeros(d, N)
    with pytest.raises(ValueError, match="C-contiguous"):
        rule.update(state, wide.t(), S_hat)
    with pytest.raises(TypeError, match="expected float32"):
        rule.update(state, torch.zeros(N, d, dtype=torch.float64), S_hat)
    with pytest.raises(TypeError, match="float32 or float64"):
        rule.update(state, torch.zeros(N, d, dtype=torch.float16), S_hat)
    with pytest.raises(afg.ShapeError):
        rule.update(state, torch.zeros(N, d + 1), S_hat)
    bad = S_hat.clone()
    bad[0, 0] = float("nan")
    S = torch.zeros(N, d)
    with pytest.raises(afg.NumericError):
        rule.update(state, S, bad)
    assert torch.count_nonzero(S) == 0
    assert torch.all(wide == 0)
    leaf = torch.zeros(N, d, requires_grad=True)
    with pytest.raises(ValueError, match="detach"):
        rule.update(state, leaf, S_hat)
    assert torch.count_nonzero(leaf.detach()) == 0


def test_views_whose_memory_is_not_their_values_are_refused(tensor_path):
    N, d = 8, 6
    rule = afg.Rule("cut3r")
    state = rule.make_state(afg.GateShape(tokens=N, channels=d))
    S = torch.zeros(N, d)
    negated = torch._neg_view(torch.ones(N, d))  # memory holds 1, values are -1
    with pytest.raises((ValueError, RuntimeError), match="neg"):
        rule.update(state, S, negated)
    sparse = torch.ones(N, d).to_sparse()
    with pytest.raises((ValueError, TypeError, RuntimeError), match="[Ss]parse|strided|dense"):
        rule.update(state, S, sparse)
    assert torch.count_nonzero(S) == 0


def test_a_cuda_tensor_without_the_cuda_executor_is_refused():
    if afg._has_cuda:
        pytest.skip("this build has the CUDA executor (test_cuda_update_equals_the_cpu_update)")
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device (this torch cannot make a CUDA tensor)")
    N, d = 8, 6
    rule = afg.Rule("cut3r")
    state = rule.make_state(afg.GateShape(tokens=N, channels=d))
    with pytest.raises(ValueError, match="CUDA"):
        rule.update(state, torch.zeros(N, d, device="cuda"), torch.ones(N, d, device="cuda"))


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda t: np.dtype(t).name)
def test_cuda_update_equals_the_cpu_update(dtype, tensor_path):
    """S and Ŝ on the GPU: the library's CUDA executor, in place, within one rounding of the CPU (nvcc's FMA), the same
    α and norms to 1e-12; refusals of mixed memory, of a rule that reads Ŝ on the host, of NaN (nothing written)."""
    if not afg._has_cuda:
        pytest.skip("this build has no CUDA executor (configure with -DAFG_ENABLE_CUDA=ON)")
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    spec = "afg-pose:tau=1.25,T=0.5"
    S0, frames = support.make_frames(dtype)
    cpu_S = torch.from_numpy(S0.copy())
    gpu_S = cpu_S.cuda()
    ptr = gpu_S.data_ptr()
    cpu_rule, gpu_rule = afg.Rule(spec, dtype=np.dtype(dtype).name), afg.Rule(spec, dtype=np.dtype(dtype).name)
    shape = afg.GateShape(tokens=S0.shape[0], channels=S0.shape[1], image_feature_dim=len(frames[0][1]),
                          pose_feature_dim=len(frames[0][2]))
    cpu_state, gpu_state = cpu_rule.make_state(shape), gpu_rule.make_state(shape)
    eps = float(np.finfo(dtype).eps)
    for t, (S_hat, g, p, _) in enumerate(frames):
        want = cpu_rule.update(cpu_state, cpu_S, torch.from_numpy(S_hat), image_feature=g, pose_feature=p)
        got = gpu_rule.update(gpu_state, gpu_S, torch.from_numpy(S_hat).cuda(), image_feature=g, pose_feature=p)
        assert gpu_S.data_ptr() == ptr
        assert got.alpha == want.alpha and got.bypass == want.bypass
        assert abs(got.update_norm - want.update_norm) <= 1e-12 * max(1.0, want.update_norm)
        diff = (gpu_S.cpu() - cpu_S).abs().max().item()
        assert diff <= 4 * eps * max(1.0, cpu_S.abs().max().item()), f"frame {t}: {diff}"
    with pytest.raises(ValueError, match="same CUDA device"):
        gpu_rule.update(gpu_state, gpu_S, torch.from_numpy(frames[0][0]), image_feature=frames[0][1],
                        pose_feature=frames[0][2])
    memix = afg.Rule("ttt3r+memix:k=4", dtype=np.dtype(dtype).name)
    with pytest.raises(ValueError, match="host"):
        memix.update(memix.make_state(shape), gpu_S, gpu_S.clone())
    before = gpu_S.clone()
    bad = gpu_S.clone()
    bad[0, 0] = float("nan")
    with pytest.raises(afg.NumericError):
        gpu_rule.update(gpu_state, gpu_S, bad, image_feature=frames[0][1], pose_feature=frames[0][2])
    assert torch.equal(gpu_S, before)
