"""afg.Rule on numpy arrays: the update through Python equals the C++ library bit for bit (update_reference.cpp) and
the update equation S + G ⊙ (Ŝ − S), G = α·β, within rounding; in place; specs; threads."""
import threading

import numpy as np
import pytest

import afg
import support

SPECS = ["cut3r", "ttt3r", "afg-img", "afg-pose:tau=1.25,T=0.5", "fixed:0.3", "alpha-only:pose", "or(img,pose)",
         "weighted(img,pose)", "afg-img:tau=0.2,T=0.1,norm=l2,floor=0.15"]
DTYPES = [np.float32, np.float64]


def same_report(rep, ref):
    """The report's alpha, beta_mean, gate_mean, update_norm equal the C++ ones exactly (NaN where both are)."""
    mine = (rep.alpha, rep.beta_mean, rep.gate_mean, rep.update_norm)
    return all(a == b or (np.isnan(a) and np.isnan(b)) for a, b in zip(mine, ref))


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda t: np.dtype(t).name)
@pytest.mark.parametrize("spec", SPECS)
def test_update_equals_cpp_bitwise(spec, dtype):
    S0, frames = support.make_frames(dtype)
    expected = support.cpp_update(spec, dtype, S0, frames)
    S = S0.copy()
    got = support.py_update(afg, spec, dtype, S, frames)
    for t, ((S_py, rep, _, _), (S_cpp, ref)) in enumerate(zip(got, expected)):
        assert S_py.tobytes() == S_cpp.tobytes(), f"frame {t}: S differs from the C++ call"
        assert same_report(rep, ref), f"frame {t}: report {rep} != C++ {ref}"


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda t: np.dtype(t).name)
@pytest.mark.parametrize("spec", SPECS)
def test_update_is_the_gate_equation(spec, dtype):
    # S_t = S_{t-1} + G ⊙ (Ŝ − S_{t-1}) with G = α·β (β = 1 where the rule has no attention term), computed in numpy
    S0, frames = support.make_frames(dtype)
    S = S0.copy()
    got = support.py_update(afg, spec, dtype, S, frames)
    eps = np.finfo(dtype).eps
    prev = S0
    for t, ((S_py, rep, G, beta), (S_hat, _, _, _)) in enumerate(zip(got, frames)):
        assert rep.frame == t and rep.bypass == (t == 0)
        if rep.bypass:
            np.testing.assert_array_equal(G, 1)
        else:
            b = beta if (beta is not None and afg.Rule(spec).needs.attention) else np.ones_like(G)
            np.testing.assert_allclose(G, rep.alpha * b.astype(np.float64), rtol=4 * eps, atol=0)
        expect = prev.astype(np.float64) + G.astype(np.float64)[:, None] * (S_hat.astype(np.float64) - prev)
        bound = 4 * eps * (np.abs(prev) + np.abs(S_hat)).astype(np.float64)
        assert np.all(np.abs(S_py - expect) <= bound), f"frame {t}: max err {np.max(np.abs(S_py - expect))}"
        norm = np.sqrt(np.sum((G.astype(np.float64)[:, None] * (S_hat.astype(np.float64) - prev)) ** 2))
        assert rep.update_norm == pytest.approx(norm, rel=1e-5 if dtype == np.float32 else 1e-12)
        prev = S_py


def test_novelty_gates_vary_and_cut3r_copies():
    # the specs above are not all the same rule: after the bypass frame α differs between novelty gates and fixed
    S0, frames = support.make_frames(np.float64)
    alphas = {spec: [r.alpha for _, r, _, _ in support.py_update(afg, spec, np.float64, S0.copy(), frames)]
              for spec in ("afg-img", "fixed:0.3", "cut3r")}
    assert alphas["fixed:0.3"][1:] == [0.3] * 3
    assert alphas["cut3r"] == [1.0] * 4
    # afg-img from its definition (docs/gate-rules.md): α_t = σ((‖g_t − g_{t−1}‖₂ − τ)/T), τ = T = 1
    for t in range(1, len(frames)):
        n = float(np.linalg.norm(frames[t][1] - frames[t - 1][1]))
        assert alphas["afg-img"][t] == pytest.approx(1.0 / (1.0 + np.exp(-(n - 1.0))), rel=1e-12), f"frame {t}"


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda t: np.dtype(t).name)
def test_update_writes_the_callers_memory(dtype):
    S0, frames = support.make_frames(dtype, frames=2)
    rule = afg.Rule("alpha-only:fixed:0.5", dtype=np.dtype(dtype).name)
    state = rule.make_state(support.gate_shape(afg))
    S = S0.copy()
    alias = S[:]  # a second view of the same buffer
    address = S.__array_interface__["data"][0]
    for S_hat, _, _, _ in frames:
        before = S.copy()
        report = rule.update(state, S, S_hat)
        assert isinstance(report, afg.FrameReport)
        assert S.__array_interface__["data"][0] == address
        assert np.shares_memory(alias, S) and not np.array_equal(S, before)
        np.testing.assert_array_equal(alias, S)
    assert state.frame == 2


def test_other_buffer_objects_are_accepted():
    # the buffer protocol, not numpy: a memoryview of a bytearray is updated in place
    N, d = 4, 3
    raw = bytearray(np.zeros((N, d), np.float32).tobytes())
    S = memoryview(raw).cast("B").cast("f", (N, d))
    S_hat = np.full((N, d), 2.0, np.float32)
    rule = afg.Rule("cut3r")
    rule.update(rule.make_state(afg.GateShape(tokens=N, channels=d)), S, S_hat)
    np.testing.assert_array_equal(np.frombuffer(raw, np.float32), 2.0)


def test_parse_spec_is_canonical():
    for spec in SPECS + ["ttt3r+memix:patches=16,k=15", "ttsa3r", "and(img,pose)"]:
        canon = afg.parse_spec(spec)
        assert afg.parse_spec(canon) == canon
        assert afg.Rule(spec).spec == canon
        assert afg.Rule(canon, dtype="float64").spec == canon
    assert afg.parse_spec("cut3r") == "cut3r"


def test_shape_and_needs():
    shape = afg.GateShape(tokens=3, channels=2)
    assert (shape.tokens, shape.channels, shape.patches) == (3, 2, 0)
    needs = afg.Rule("afg-pose").needs
    assert needs.pose_feature and not needs.image_feature and needs.attention
    assert not afg.Rule("cut3r").needs.attention
    assert afg.Rule("ttt3r", dtype=np.float64).dtype == "float64"


def test_threads_over_their_own_states():
    # four streams at once (the GIL released during the update) give what each gives alone
    spec, dtype = "afg-img", np.float64
    inputs = [support.make_frames(dtype, frames=6, seed=s) for s in range(4)]
    alone = [support.py_update(afg, spec, dtype, S0.copy(), fr)[-1][0] for S0, fr in inputs]
    results = [None] * 4

    def stream(i):
        S0, fr = inputs[i]
        for _ in range(20):
            results[i] = support.py_update(afg, spec, dtype, S0.copy(), fr)[-1][0]

    threads = [threading.Thread(target=stream, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, r in zip(alone, results):
        assert a.tobytes() == r.tobytes()
