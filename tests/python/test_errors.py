"""Every error of the module: the library's (SpecError with its caret, ShapeError, NumericError) as Python exceptions,
and the refusals of the binding (dtype, layout, read-only); nothing is written when one is raised."""
import numpy as np
import pytest

import afg
import support

N, d = 6, 5


def stream(spec="alpha-only:fixed:0.5", dtype=np.float32, **shape):
    rule = afg.Rule(spec, dtype=np.dtype(dtype).name)
    state = rule.make_state(afg.GateShape(tokens=N, channels=d, **shape))
    rng = np.random.default_rng(3)
    S = rng.standard_normal((N, d)).astype(dtype)
    S_hat = rng.standard_normal((N, d)).astype(dtype)
    return rule, state, S, S_hat


def refused(exc, match, rule, state, S, S_hat, **kw):
    """update() raises `exc` matching `match` and leaves S and the state's frame count as they were."""
    before, frame = np.array(S, copy=True), state.frame
    with pytest.raises(exc, match=match):
        rule.update(state, S, S_hat, **kw)
    np.testing.assert_array_equal(np.asarray(S), before)
    assert state.frame == frame


def test_hierarchy():
    assert issubclass(afg.SpecError, afg.Error) and issubclass(afg.Error, ValueError)
    assert issubclass(afg.ShapeError, afg.Error) and issubclass(afg.NumericError, afg.Error)
    assert issubclass(afg.ModelError, RuntimeError)


def test_spec_error_points_at_the_fault():
    with pytest.raises(afg.SpecError) as e:
        afg.Rule("afg-img:tua=1")
    lines = str(e.value).splitlines()
    assert lines[0].startswith("afg: bad gate spec: expected")
    assert lines[1].strip() == "afg-img:tua=1"
    assert lines[2].index("^") - lines[1].index("a") == 8  # under the 't' of 'tua'
    assert e.value.spec == "afg-img:tua=1" and e.value.position == 8
    with pytest.raises(afg.SpecError):
        afg.parse_spec("or(img)")
    with pytest.raises(ValueError):  # catchable as a plain ValueError
        afg.parse_spec("")


def test_shape_error():
    rule, state, S, S_hat = stream()
    refused(afg.ShapeError, "state S", rule, state, np.zeros((N, d + 1), np.float32), S_hat)
    refused(afg.ShapeError, "candidate", rule, state, S, S_hat[:-1].copy())
    refused(afg.ShapeError, "2 dimensions", rule, state, S.reshape(-1), S_hat)
    with pytest.raises(afg.Error):  # a rule that needs a shape field the shape leaves 0
        afg.Rule("afg-img").make_state(afg.GateShape(tokens=N, channels=d))


def test_missing_signal():
    rule, state, S, S_hat = stream("alpha-only:img", image_feature_dim=4)
    rule.update(state, S.copy(), S_hat, image_feature=np.ones(4, np.float32))  # the bypass frame
    refused(afg.Error, "image", rule, state, S, S_hat)
    refused(afg.ShapeError, "image", rule, state, S, S_hat, image_feature=np.ones(5, np.float32))


def test_keyword_arguments_checked():
    rule, state, S, S_hat = stream("alpha-only:img", image_feature_dim=4)
    g = np.ones(4, np.float32)
    rule.update(state, S.copy(), S_hat, image_feature=g)  # the bypass frame
    refused(TypeError, "unexpected keyword argument 'image_feture'", rule, state, S, S_hat, image_feture=g)
    refused(TypeError, "update: expected a bool", rule, state, S, S_hat, image_feature=g, update="no")
    refused(TypeError, "check_finite: expected a bool", rule, state, S, S_hat, image_feature=g, check_finite=None)
    with pytest.raises(TypeError):  # signals are keyword-only
        rule.update(state, S, S_hat, g)
    # numpy's bool and None for an absent signal are accepted; update=False reads the frame and writes nothing
    before = S.copy()
    report = rule.update(state, S, S_hat, image_feature=g, pose_feature=None, update=np.bool_(False))
    assert not report.update
    np.testing.assert_array_equal(S, before)


def test_numeric_error():
    rule, state, S, S_hat = stream()
    bad = S_hat.copy()
    bad[2, 3] = np.nan
    refused(afg.NumericError, "non-finite|NaN|finite", rule, state, S, bad)
    S_inf = S.copy()
    S_inf[0, 0] = np.inf
    refused(afg.NumericError, "finite|Inf|inf", rule, state, S_inf, S_hat)


def test_parameter_out_of_domain():
    # a spec's parameter outside its domain is a spec error pointing at the value
    for spec, at in (("fixed:2", 6), ("afg-img:T=0", 10), ("afg-pose:floor=1.5", 15)):
        with pytest.raises(afg.SpecError) as e:
            afg.Rule(spec)
        assert e.value.position == at, str(e.value)


def test_non_contiguous_refused():
    rule, state, S, S_hat = stream()
    wide = np.zeros((N, 2 * d), np.float32)
    refused(ValueError, "C-contiguous", rule, state, wide[:, ::2], S_hat)
    refused(ValueError, "C-contiguous", rule, state, np.asfortranarray(S), S_hat)
    refused(ValueError, "C-contiguous", rule, state, S, np.asfortranarray(S_hat))


def test_read_only_refused():
    rule, state, S, S_hat = stream()
    S.setflags(write=False)
    refused(ValueError, "writable", rule, state, S, S_hat)
    ro_hat = S_hat.copy()
    ro_hat.setflags(write=False)
    rule.update(state, S.copy(), ro_hat)  # a read-only Ŝ is fine: it is only read


def test_byte_order_and_buffers_other_than_numpy_refused():
    rule, state, S, S_hat = stream()
    refused(TypeError, "native byte order", rule, state, S.astype(">f4"), S_hat)
    read_only = memoryview(S.tobytes()).cast("f", S.shape)  # the buffer protocol, not numpy: a read-only buffer
    refused(ValueError, "writable", rule, state, read_only, S_hat)
    ints = memoryview(bytearray(S.nbytes)).cast("i", S.shape)
    refused(TypeError, "buffer format 'i'", rule, state, ints, S_hat)


def test_dtype_refused():
    rule, state, S, S_hat = stream(dtype=np.float32)
    refused(TypeError, "expected float32", rule, state, S.astype(np.float64), S_hat)
    refused(TypeError, "expected float32", rule, state, S, S_hat.astype(np.float64))
    refused(TypeError, "float32 or float64", rule, state, S.astype(np.int32), S_hat)
    refused(TypeError, "buffer protocol", rule, state, S.tolist(), S_hat)
    rule64 = afg.Rule("alpha-only:fixed:0.5", dtype="float64")
    with pytest.raises(TypeError, match="state made by a float64 rule"):
        rule64.update(state, S.astype(np.float64), S_hat.astype(np.float64))
    with pytest.raises(TypeError, match="dtype"):
        afg.Rule("cut3r", dtype="int8")


def test_model_errors(tmp_path):
    with pytest.raises(afg.ModelError):
        afg.Model.load(str(tmp_path / "missing"))
    with pytest.raises((afg.ModelError, afg.Error, ValueError)):
        afg.Model.random("no-such-preset", 0)
    model = afg.Model.load(support.DATA + "/golden_linear")
    session = afg.Session(model, "cut3r", size=64)
    with pytest.raises(TypeError, match="uint8"):
        session.step(np.zeros((48, 64, 3), np.float32))
    with pytest.raises(afg.ShapeError):
        session.step(np.zeros((48, 64), np.uint8))
    with pytest.raises(afg.ShapeError, match=r"H x W x 3 RGB array, got shape \(48, 64, 4\)"):
        session.step(np.zeros((48, 64, 4), np.uint8))
    with pytest.raises(afg.ShapeError, match="1 to 134217728 pixels"):
        session.step(np.zeros((0, 64, 3), np.uint8))
    # refused from its shape alone: the 1.2 GB a copy of this broadcast view would take is never allocated
    with pytest.raises(afg.ShapeError, match=r"got shape \(20000, 20000, 3\)"):
        session.step(np.broadcast_to(np.zeros((1, 1, 3), np.uint8), (20000, 20000, 3)))
    chw = np.zeros((3, 48, 64), np.float32)
    chw[2, 7, 9] = np.inf
    with pytest.raises(afg.NumericError, match="image .*finite values, got inf at channel 2, row 7, column 9"):
        session.step_normalized(chw)
    with pytest.raises(afg.SpecError):
        afg.Session(model, "cut3rr")
    with pytest.raises(TypeError, match="float32 rule"):
        afg.Session(model, afg.Rule("cut3r", dtype="float64"))
