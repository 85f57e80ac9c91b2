"""train/train.py end to end on rendered sequences: a run interrupted and resumed from OUT/last.pth ends with the very
weights of an uninterrupted run (seeded batches, saved optimiser state), and its exported model folder loads; the
model card's recorded stages give back what the shipped card says of them."""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
torch = pytest.importorskip("torch")
import cut3r_torch  # noqa: E402

TOOL = os.environ.get("AFG_RENDER_SCENES")
pytestmark = pytest.mark.skipif(not TOOL, reason="AFG_RENDER_SCENES (the afg_render_scenes binary) is not set")


def train(data, out, *extra):
    cmd = [sys.executable, os.path.join(ROOT, "train", "train.py"), "--data", str(data), "--out", str(out),
           "--preset", "tiny", "--steps", "4", "--batch", "1", "--frames", "3", "--threads", "1", "--warmup", "2",
           "--log-every", "1", "--save-every", "2", *extra]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def render(tmp_path, seeds, name="data", frames=8):
    """frames-frame 64x48 rendered sequences of the given seeds ("a:b") in tmp_path/name."""
    data = tmp_path / name
    r = subprocess.run([TOOL, "--spec", f"synthetic:room,frames={frames},size=64x48", "--seeds", seeds, "--out",
                        str(data)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return data


def assert_usage_error(data, out, message, *args):
    """train.py with these arguments stops with argparse's usage error (exit 2) saying message."""
    bad = subprocess.run([sys.executable, os.path.join(ROOT, "train", "train.py"), "--data", str(data), "--out",
                          str(out), *args], capture_output=True, text=True)
    assert bad.returncode == 2 and message in bad.stderr, bad.stderr


def assert_resume_matches(data, tmp_path, *args):
    """A run with these arguments, stopped after step 2 and resumed, ends with the weights of an uninterrupted one
    (returned)."""
    train(data, tmp_path / "full", *args)
    train(data, tmp_path / "resumed", "--stop-after", "2", *args)
    train(data, tmp_path / "resumed", *args)
    a = torch.load(tmp_path / "full" / "last.pth")["model"]
    b = torch.load(tmp_path / "resumed" / "last.pth")["model"]
    for k in a:
        assert torch.equal(a[k], b[k]), k
    return a


def test_resume_matches_uninterrupted(tmp_path):
    data = render(tmp_path, "0:2")
    full = train(data, tmp_path / "full")
    assert "steps/s" in full and "wrote" in full
    part = train(data, tmp_path / "resumed", "--stop-after", "2", "--no-export")
    assert "stopped at step 2" in part and not os.path.exists(tmp_path / "resumed" / "model.pth")
    rest = train(data, tmp_path / "resumed")
    assert "resumed" in rest and "at step 2" in rest
    a = torch.load(tmp_path / "full" / "last.pth")["model"]
    b = torch.load(tmp_path / "resumed" / "last.pth")["model"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    init = cut3r_torch.CUT3R(torch.load(tmp_path / "full" / "last.pth")["config"]).state_dict()
    assert any(not torch.equal(a[k], init[k]) for k in a), "training changed no weight"
    losses = [float(line.split("loss")[1].split()[0]) for line in full.splitlines() if line.startswith("step")]
    assert len(losses) == 4 and all(np.isfinite(losses))
    assert (tmp_path / "full" / "loss.svg").read_text().startswith("<svg")
    model = cut3r_torch.CUT3R.from_folder(str(tmp_path / "full" / "model"))
    for k, v in model.state_dict().items():
        assert torch.equal(v, a[k]), k


def test_constant_pose_memory(tmp_path):
    """--constant-pose-memory: after training, the memory after any frame is bitwise its initial value (the write
    blocks return their input), every other part still trains, and a run trained with writes refuses the flag."""
    data = render(tmp_path, "0:1")
    train(data, tmp_path / "const", "--constant-pose-memory", "--no-export")
    ck = torch.load(tmp_path / "const" / "last.pth")
    model = cut3r_torch.CUT3R(ck["config"])
    model.load_state_dict(ck["model"])
    model.eval()
    S, mem0 = model.initial_state(1)
    mem = mem0
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for t in range(3):
            _, S, mem = model.step(torch.rand(1, 3, 48, 64, generator=g) * 2 - 1, S, mem, t == 0)
            assert torch.equal(mem, mem0), f"frame {t}: the pose memory changed"
    init = cut3r_torch.CUT3R(ck["config"]).state_dict()
    assert not torch.equal(ck["model"]["pose_retriever.proj_q.weight"], init["pose_retriever.proj_q.weight"])
    # A free-running memory: without the flag the same step changes it (the check above can fail).
    train(data, tmp_path / "free", "--no-export", "--steps", "2")
    ck2 = torch.load(tmp_path / "free" / "last.pth")
    free = cut3r_torch.CUT3R(ck2["config"])
    free.load_state_dict(ck2["model"])
    with torch.no_grad():
        S, m0 = free.initial_state(1)
        _, _, m1 = free.step(torch.zeros(1, 3, 48, 64), S, m0, True)
    assert not torch.equal(m1, m0)
    cmd = [sys.executable, os.path.join(ROOT, "train", "train.py"), "--data", str(data), "--out",
           str(tmp_path / "free"), "--preset", "tiny", "--steps", "4", "--batch", "1", "--frames", "3", "--threads",
           "1", "--constant-pose-memory"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode != 0 and "not zero" in r.stderr, r.stdout + r.stderr


def test_burn_in_range(tmp_path):
    """--burn-in-max draws each step's burn-in from the step's seed: a resumed run still ends with the uninterrupted
    run's weights; a range whose top is below its bottom is a usage error naming both."""
    data = render(tmp_path, "0:1")
    args = ("--burn-in", "0", "--burn-in-max", "4", "--max-stride", "1", "--no-export")
    assert_resume_matches(data, tmp_path, *args)
    assert_usage_error(data, tmp_path / "bad", "--burn-in-max 1 is below --burn-in 3", "--burn-in", "3",
                       "--burn-in-max", "1")


def test_rule_reaches_the_windows(tmp_path):
    """--rule ttt3r writes S through β in the training windows: the same seeded run ends with other weights than under
    cut3r (full writes)."""
    data = render(tmp_path, "0:1")
    train(data, tmp_path / "cut3r", "--rule", "cut3r", "--no-export")
    train(data, tmp_path / "ttt3r", "--rule", "ttt3r", "--no-export")
    a = torch.load(tmp_path / "cut3r" / "last.pth")["model"]
    b = torch.load(tmp_path / "ttt3r" / "last.pth")["model"]
    assert any(not torch.equal(a[k], b[k]) for k in a), "the rule changed nothing"


def test_chunks_carry_the_state(tmp_path):
    """--chunks: run_sequence over the chunks of a window, each started from the state and memory the previous one
    returned, gives the outputs of one run over the whole window (the first frame's full write happens once, at the
    window's start); a run trained in chunks resumes to the uninterrupted run's weights, and --chunks 0 is refused."""
    import train as train_py
    model = cut3r_torch.CUT3R(train_py.model_config("tiny"))
    train_py.init_weights(model, 0)
    model.eval()
    g = torch.Generator().manual_seed(1)
    img = torch.rand(1, 6, 3, 48, 64, generator=g) * 2 - 1
    with torch.no_grad():
        whole = train_py.run_sequence(model, img, rule="ttt3r")
        carry, parts = None, []
        for c in range(3):
            pred, carry = train_py.run_sequence(model, img[:, 2 * c:2 * c + 2], rule="ttt3r", carry=carry,
                                                return_state=True)
            parts.append(pred)
    for k in train_py.OUT_KEYS:
        joined = torch.cat([p[k] for p in parts], 1)
        assert torch.allclose(joined, whole[k], rtol=1e-5, atol=1e-6), k
    # a chunk started afresh (no carry) is not the continuation: the check above can fail
    with torch.no_grad():
        fresh = train_py.run_sequence(model, img[:, 2:4], rule="ttt3r")
    assert not torch.allclose(fresh["camera_pose"], whole["camera_pose"][:, 2:4], atol=1e-4)

    data = render(tmp_path, "0:1")
    args = ("--frames", "2", "--chunks", "3", "--burn-in", "0", "--burn-in-max", "2", "--max-stride", "1",
            "--no-export")
    a = assert_resume_matches(data, tmp_path, *args)
    one = train(data, tmp_path / "one", "--frames", "2", "--chunks", "1", "--max-stride", "1", "--no-export")
    assert "steps/s" in one
    c = torch.load(tmp_path / "one" / "last.pth")["model"]
    assert any(not torch.equal(a[k], c[k]) for k in a), "--chunks 3 trained as --chunks 1"
    assert_usage_error(data, tmp_path / "bad", "--chunks 0: expected at least 1", "--chunks", "0")


def test_short_data_steps(tmp_path):
    """--short-data with --short-share 1: every step trains one --frames window of the second folder, so a chunked run
    on other data ends with the weights of a plain run on that folder; with share 0.5 some steps come from each (the
    weights differ from both), and a share without a folder is refused."""
    long = render(tmp_path, "0:1", "long", frames=12)
    short = render(tmp_path, "5:7", "short")
    args = ("--frames", "2", "--max-stride", "1", "--no-export")
    train(long, tmp_path / "mixed1", "--chunks", "3", "--short-data", str(short), "--short-share", "1", *args)
    train(short, tmp_path / "plain", *args)
    train(long, tmp_path / "mixed", "--chunks", "3", "--short-data", str(short), "--short-share", "0.5", *args)
    train(long, tmp_path / "chunked", "--chunks", "3", *args)
    w = {n: torch.load(tmp_path / n / "last.pth")["model"] for n in ("mixed1", "plain", "mixed", "chunked")}
    for k in w["plain"]:
        assert torch.equal(w["mixed1"][k], w["plain"][k]), k
    for other in ("plain", "chunked"):
        assert any(not torch.equal(w["mixed"][k], w[other][k]) for k in w["mixed"]), f"share 0.5 trained as {other}"
    assert_usage_error(long, tmp_path / "bad", "--short-data and --short-share go together", "--short-share", "0.5")


def test_short_data_chunked_steps(tmp_path):
    """--short-chunks / --short-frames / --short-max-stride: with --short-share 1 every step trains chunks of the
    second folder's windows, so a run whose own windows are other chunks at another stride ends with the weights of a
    plain chunked run on that folder with those settings; one with single short windows does not; the options without
    --short-data, or out of range, are refused."""
    long = render(tmp_path, "0:1", "long", frames=12)
    short = render(tmp_path, "5:7", "short")
    args = ("--no-export",)
    train(long, tmp_path / "mixed", "--frames", "3", "--chunks", "3", "--max-stride", "1", "--short-data", str(short),
          "--short-share", "1", "--short-frames", "2", "--short-chunks", "2", "--short-max-stride", "2", *args)
    train(short, tmp_path / "plain", "--frames", "2", "--chunks", "2", "--max-stride", "2", *args)
    train(long, tmp_path / "single", "--frames", "3", "--chunks", "3", "--max-stride", "1", "--short-data", str(short),
          "--short-share", "1", "--short-frames", "2", "--short-max-stride", "2", *args)
    w = {n: torch.load(tmp_path / n / "last.pth")["model"] for n in ("mixed", "plain", "single")}
    for k in w["plain"]:
        assert torch.equal(w["mixed"][k], w["plain"][k]), k
    assert any(not torch.equal(w["single"][k], w["plain"][k]) for k in w["plain"]), "--short-chunks 2 trained as 1"
    import model_card  # the card's retrain command of such a stage keeps the short windows' shape
    args = torch.load(tmp_path / "mixed" / "last.pth")["args"]
    assert "--short-share 1 --short-frames 2 --short-max-stride 2 --short-chunks 2 " in \
        model_card.train_command(args, "runs/s", None, 12, 8)
    stage = {"args": args, "steps": 4, "wall": 36.0, "cpu": 72.0, "data": (12, 30.0), "short": (8, 30.0)}
    lines = model_card.stages_text([stage])
    assert "  - a 1 share of the steps: 2 consecutive chunks of 2 frames (every s-th frame, s in [1, 2]) from 8-frame " \
           "sequences at 30 fps instead (no burn-in)" in lines, lines
    assert lines[-1].startswith(f"- in all: {model_card.FIRST_STAGE['wall_h'] + 0.01:.2f} h wall"), lines[-1]
    assert_usage_error(long, tmp_path / "bad", "need --short-data", "--short-chunks", "2")
    for bad in (("--short-chunks", "0"), ("--short-frames", "1"), ("--short-max-stride", "0")):
        assert_usage_error(long, tmp_path / "bad", "expected at least 1 chunk, 2 frames and a stride of 1",
                           "--short-data", str(short), "--short-share", "0.5", *bad)


def test_train_only_keeps_every_other_parameter(tmp_path):
    """--train-only downstream_head.proj: the self-view head's weights move, every other parameter ends bit for bit
    at its seeded initial value; a prefix that names no parameter is refused."""
    import train as train_py
    data = render(tmp_path, "0:2")
    train(data, tmp_path / "head", "--train-only", "downstream_head.proj", "--no-export")
    trained = torch.load(tmp_path / "head" / "last.pth")["model"]
    initial = cut3r_torch.CUT3R(train_py.model_config("tiny"))
    train_py.init_weights(initial, 0)
    moved = {k for k, v in initial.state_dict().items() if not torch.equal(trained[k], v)}
    assert moved, "nothing was trained"
    assert all(k.startswith("downstream_head.proj.") for k in moved), sorted(moved)
    import model_card  # the card's retrain command of such a stage keeps the flag
    args = torch.load(tmp_path / "head" / "last.pth")["args"]
    assert "--train-only downstream_head.proj " in model_card.train_command(args, "runs/s", None, 8)
    bad = subprocess.run([sys.executable, os.path.join(ROOT, "train", "train.py"), "--data", str(data), "--out",
                          str(tmp_path / "bad"), "--preset", "tiny", "--train-only", "no_such_head"],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "--train-only no_such_head: no parameter starts with it" in bad.stderr, bad.stderr


def test_recorded_stages_retrain_as_the_shipped_card_says():
    """train/model_card.py's RECORDED_STAGES (stages 2-5 and stage 5's graft, whose run folders are not kept) give
    back the retrain commands and the training lines that the shipped card wrote from their runs (the card's later
    stages follow them)."""
    import model_card
    with open(os.path.join(ROOT, "models", "cut3r-small", "README.md")) as f:
        card = f.read()
    retrain = card.split("## Retrain", 1)[1].split("```")[1].strip().splitlines()
    stages = model_card.recorded_stages()
    expected = model_card.retrain_commands(stages)
    assert retrain[:len(expected)] == expected
    for st in stages:
        assert f"{st['wall'] / 3600:.2f} h wall, {st['cpu'] / 3600:.2f} CPU-hours" in card
    for line in model_card.stages_text(stages)[:-1]:  # the last line sums every stage, the card's later ones too
        assert line in card.splitlines(), line


def test_card_of_a_weight_average():
    """--average N:K:S puts train/graft.py's averaging command after stage N, the next stage starts from its output,
    and the training line names both stages and the shares; malformed items and stages outside the chain are
    refused with what was expected."""
    import model_card
    stages = model_card.recorded_stages()
    stages += [dict(stages[-1], graft=None, args=dict(stages[-1]["args"], seed=s)) for s in (40, 41)]  # stages 6, 7
    model_card.add_average(stages, "6:5:0.5")
    retrain = model_card.retrain_commands(stages)
    average = ("/usr/bin/python3 train/graft.py --model runs/stage6/model --take-from runs/stage5/grafted --share 0.5 "
               "--out runs/stage6/grafted")
    assert average in retrain
    stage7 = [c for c in retrain if "--out runs/stage7 " in c and "--init" in c]
    assert len(stage7) == 1 and "--init runs/stage6/grafted " in stage7[0], stage7
    assert retrain.index(average) < retrain.index(stage7[0])
    text = model_card.stages_text(stages)
    assert any(line.startswith("- then every parameter averaged, 0.5 of stage 6's weights and 0.5 of stage 5's "
                               "(`train/graft.py --share 0.5`") for line in text), text
    for bad, said in [("6:5", "expected N:K:S"), ("9:5:0.5", "expected 2 <= N <= 7"), ("6:6:0.5", "1 <= K < N"),
                      ("7:5:1", "a share S in (0, 1)"), ("6:5:half", "S a share"),
                      ("6:4:0.5", "stage 6 already has a graft")]:
        with pytest.raises(ValueError, match=re.escape(said)):
            model_card.add_average(stages, bad)


def test_card_of_a_branched_chain():
    """--from N:K starts stage N from stage K's weights (the card's line and its --init say so), --take N:K:PREFIXES
    puts train/graft.py's command for those parameters from stage K after stage N, and the next stage starts from
    its output; malformed items and stages outside the chain are refused with what was expected."""
    import model_card
    stages = model_card.recorded_stages()
    stages += [dict(stages[-1], graft=None, args=dict(stages[-1]["args"], seed=s)) for s in (40, 41, 42)]  # 6, 7, 8
    model_card.add_start(stages, "8:6")
    model_card.add_take(stages, "7:6:downstream_head.pose_head")
    retrain = model_card.retrain_commands(stages)
    take = ("/usr/bin/python3 train/graft.py --model runs/stage7/model --take-from runs/stage6/model "
            "--prefixes downstream_head.pose_head --out runs/stage7/grafted")
    assert take in retrain
    init = {n: [c for c in retrain if f"--out runs/stage{n} " in c and "--init" in c] for n in (7, 8)}
    assert len(init[7]) == 1 and "--init runs/stage6/model " in init[7][0], init[7]
    assert len(init[8]) == 1 and "--init runs/stage6/model " in init[8][0], init[8]
    assert retrain.index(init[7][0]) < retrain.index(take) < retrain.index(init[8][0])
    text = model_card.stages_text(stages)
    assert any(line.startswith("- stage 8: ") and "from stage 6's weights" in line for line in text), text
    assert any(line.startswith("- stage 7: ") and "from stage 6's weights" in line for line in text), text
    assert any(line.startswith("- then the parameters whose names start with `downstream_head.pose_head` taken from "
                               "stage 6's weights, the rest from stage 7's") for line in text), text
    for add, bad, said in [(model_card.add_start, "8", "expected N:K"), (model_card.add_start, "9:6", "2 <= N <= 8"),
                           (model_card.add_start, "8:8", "1 <= K < N"), (model_card.add_take, "7:6", "N:K:PREFIXES"),
                           (model_card.add_take, "8:7:,", "comma-separated starts"),
                           (model_card.add_take, "7:5:enc_blocks.", "stage 7 already has a graft")]:
        with pytest.raises(ValueError, match=re.escape(said)):
            add(stages, bad)


def taken_frames(cams, poses):
    """The indices of the frames a window took, found by their camera poses in the sequence (cams)."""
    return [int(np.flatnonzero([np.array_equal(c, p) for c in cams])[0]) for p in poses]


def drawn_steps(seqs, windows, frames, max_stride, min_stride, per_frame=False):
    """The steps between consecutive frames of each of `windows` windows drawn from sequence 0 (seed 0), one set
    per window."""
    cams, rng = seqs.seqs[0]["camera_to_world"], np.random.default_rng(0)
    return [set(np.diff(taken_frames(cams, seqs.windows(rng, 1, frames, max_stride, min_stride, per_frame)[0][2]))
                .tolist()) for _ in range(windows)]


def test_min_stride(tmp_path):
    """--min-stride bounds the strides a window is drawn with from below: windows of 4 frames from a 16-frame
    sequence at strides [3, 5] step by 3, 4 or 5, and all three occur; a bound outside [1, --max-stride] is a usage
    error naming both."""
    import train as train_py
    data = render(tmp_path, "0:1", frames=16)
    per_window = drawn_steps(train_py.Sequences(str(data)), 60, 4, 5, 3)
    assert all(len(steps) == 1 for steps in per_window), per_window  # one stride per window
    strides = set().union(*per_window)
    assert strides == {3, 4, 5}, strides
    assert_usage_error(data, tmp_path / "bad", "--min-stride 3 --max-stride 2: expected 1 <= --min-stride <= "
                       "--max-stride", "--min-stride", "3", "--max-stride", "2")
    assert_usage_error(data, tmp_path / "bad", "--min-stride 0 --max-stride 2: expected 1 <= --min-stride",
                       "--min-stride", "0", "--max-stride", "2")


def test_stride_per_frame(tmp_path):
    """--stride-per-frame draws every frame's step on its own in [--min-stride, --max-stride]: the frames a window
    takes (found by their camera poses in the sequence) step by 2 or 3, both steps occur, and some window mixes
    them; a run with it trains and resumes as train.py's other options do."""
    import train as train_py
    data = render(tmp_path, "0:1", frames=24)
    per_window = drawn_steps(train_py.Sequences(str(data)), 30, 5, 3, 2, per_frame=True)
    steps, mixed = set().union(*per_window), any(len(d) > 1 for d in per_window)
    assert steps == {2, 3} and mixed, (steps, mixed)
    args = ("--stride-per-frame", "--min-stride", "1", "--max-stride", "3", "--no-export")
    assert_resume_matches(data, tmp_path, *args)


def test_stride_per_frame_with_pauses(tmp_path):
    """--stride-per-frame --min-stride 0: some frames repeat the one before (a pause of the camera): the steps a
    window takes are 0 or 1, both occur; a run with it resumes, and the model card's command keeps --min-stride 0
    (a flag left out would retrain at the default, 1); --max-stride 0 is a usage error."""
    import train as train_py
    data = render(tmp_path, "0:1", frames=16)
    steps = set().union(*drawn_steps(train_py.Sequences(str(data)), 30, 5, 1, 0, per_frame=True))
    assert steps == {0, 1}, steps
    assert_usage_error(data, tmp_path / "bad", "--min-stride 0 --max-stride 0: expected 0 <= --min-stride",
                       "--stride-per-frame", "--min-stride", "0", "--max-stride", "0")
    assert_resume_matches(data, tmp_path, "--stride-per-frame", "--min-stride", "0", "--max-stride", "2",
                          "--no-export")
    import model_card
    args = torch.load(tmp_path / "full" / "last.pth")["args"]
    assert "--min-stride 0 " in model_card.train_command(args, "runs/s", None, 16)


def test_reverse_share(tmp_path):
    """--reverse-share plays a share of the windows backwards: at share 1 a window's frames, depths and cameras all
    step back through the sequence (the drawn frames in reverse order); at 0.5, over 40 steps, both directions occur
    on the frames drawn at share 0 (a draw of its own); at 0 the drawn windows pass unchanged; a share outside [0, 1]
    is a usage error; a run with it resumes as train.py's other options do."""
    import train as train_py
    data = render(tmp_path, "0:1", frames=16)
    seqs = train_py.Sequences(str(data))
    seq = seqs.seqs[0]
    backwards_seen = set()
    for step in range(40):
        drawn = seqs.windows(np.random.default_rng([0, step]), 1, 4, 3, 2)
        forward = taken_frames(seq["camera_to_world"], drawn[0][2])
        assert train_py.some_played_backwards(drawn, 0.0, 0, step) is drawn
        frames, depth, c2w, _ = train_py.some_played_backwards(drawn, 1.0, 0, step)[0]
        back = taken_frames(seq["camera_to_world"], c2w)
        assert back == forward[::-1] and np.all(np.diff(back) < 0), (forward, back)
        assert np.array_equal(frames, seq["frames"][back]) and np.array_equal(depth, seq["depth"][back])
        half = taken_frames(seq["camera_to_world"], train_py.some_played_backwards(drawn, 0.5, 0, step)[0][2])
        assert half in (forward, back)
        backwards_seen.add(half == back)
    assert backwards_seen == {True, False}
    assert_usage_error(data, tmp_path / "bad", "--reverse-share 1.5: expected a share in [0, 1]", "--reverse-share",
                       "1.5")
    assert_resume_matches(data, tmp_path, "--reverse-share", "0.5", "--no-export")


def test_revisit_share(tmp_path):
    """--revisit-share turns a share of the windows back the way they came: at share 1 a window of 7 frames drawn at
    stride 1 takes the drawn frames a, a+1, .., a+t then a+t-1, .. down (t in [3, 5], written out), its frames,
    depths and cameras alike, and every turning point occurs; at 0 the drawn windows pass unchanged; at 0.5, over 40
    steps, both kinds occur; a share outside [0, 1] is a usage error; a run with it resumes as train.py's other
    options do."""
    import train as train_py
    data = render(tmp_path, "0:1", frames=16)
    seqs = train_py.Sequences(str(data))
    seq = seqs.seqs[0]
    orders = {3: [0, 1, 2, 3, 2, 1, 0], 4: [0, 1, 2, 3, 4, 3, 2], 5: [0, 1, 2, 3, 4, 5, 4]}
    turns, kinds = set(), set()
    for step in range(40):
        drawn = seqs.windows(np.random.default_rng([0, step]), 1, 7, 1)
        forward = taken_frames(seq["camera_to_world"], drawn[0][2])
        assert np.all(np.diff(forward) == 1), forward
        assert train_py.some_revisiting(drawn, 0.0, 0, step) is drawn
        frames, depth, c2w, _ = train_py.some_revisiting(drawn, 1.0, 0, step)[0]
        taken = taken_frames(seq["camera_to_world"], c2w)
        turn = taken.index(max(taken))
        assert [t - forward[0] for t in taken] == orders.get(turn), (forward, taken)
        assert np.array_equal(frames, seq["frames"][taken]) and np.array_equal(depth, seq["depth"][taken])
        turns.add(turn)
        half = taken_frames(seq["camera_to_world"], train_py.some_revisiting(drawn, 0.5, 0, step)[0][2])
        assert half in (forward, taken)
        kinds.add(half == forward)
    assert turns == {3, 4, 5} and kinds == {True, False}, (turns, kinds)
    assert_usage_error(data, tmp_path / "bad", "--revisit-share -0.1: expected a share in [0, 1]", "--revisit-share",
                       "-0.1")
    assert_resume_matches(data, tmp_path, "--revisit-share", "0.5", "--frames", "4", "--no-export")
    import model_card
    args = torch.load(tmp_path / "full" / "last.pth")["args"]
    assert "--revisit-share 0.5 " in model_card.train_command(args, "runs/s", None, 16)


def test_relative_rotation(tmp_path):
    """--relative-rotation adds its term to the loss train.py logs (the loss itself: test_train_losses.py); a gap that
    leaves a window no pair of frames, or a negative weight, is a usage error; a run with it resumes as train.py's
    other options do."""
    data = render(tmp_path, "0:1", frames=16)
    out = train(data, tmp_path / "log", "--relative-rotation", "5", "--relative-gap", "2", "--no-export")
    assert "relative " in out and "relative " not in train(data, tmp_path / "plain", "--no-export")
    assert_usage_error(data, tmp_path / "bad", "--relative-gap 3: expected fewer than the frames of every window (3)",
                       "--frames", "3", "--relative-rotation", "1", "--relative-gap", "3")
    assert_usage_error(data, tmp_path / "bad", "expected a weight >= 0 and a gap >= 1", "--relative-rotation", "-1")
    assert_resume_matches(data, tmp_path, "--relative-rotation", "5", "--relative-gap", "2", "--no-export")


def test_state_size_widens_the_initial_state(tmp_path):
    """--state-size N with --init: the model has N state tokens, each initial token a copy of the init's token at
    (i // k, j // k) of its grid (written out here for the tiny preset's 4 x 4 grid to 8 x 8), the rest of the init
    as it was; the exported folder says N and loads; sizes that are no k-fold grid are refused with both sizes; the
    model card's command keeps the flag."""
    data = render(tmp_path, "0:2")
    train(data, tmp_path / "small")
    small = torch.load(tmp_path / "small" / "last.pth")["model"]
    train(data, tmp_path / "wide", "--init", str(tmp_path / "small" / "model"), "--state-size", "64",
          "--train-only", "pose_token")
    wide = torch.load(tmp_path / "wide" / "last.pth")["model"]
    tokens, widened = small["register_tokens.weight"], wide["register_tokens.weight"]
    assert tokens.shape[0] == 16 and widened.shape == (64, tokens.shape[1])
    for i in range(8):
        for j in range(8):
            assert torch.equal(widened[8 * i + j], tokens[4 * (i // 2) + j // 2]), (i, j)
    assert all(torch.equal(small[k], wide[k]) for k in small if k not in ("register_tokens.weight", "pose_token"))
    with open(tmp_path / "wide" / "model" / "config.json") as f:
        model = json.load(f)["model"]
    assert model["state_size"] == 64 and model["state_pos_grid_width"] == 8
    import model_card
    args = torch.load(tmp_path / "wide" / "last.pth")["args"]
    assert "--state-size 64 " in model_card.train_command(args, "runs/s", None, 8)
    for n in ("48", "36"):  # 48: no square; 36: a 6 x 6 grid, not a multiple of the init's 4
        bad = subprocess.run([sys.executable, os.path.join(ROOT, "train", "train.py"), "--data", str(data), "--out",
                              str(tmp_path / f"bad{n}"), "--preset", "tiny", "--init", str(tmp_path / "small" / "model"),
                              "--state-size", n], capture_output=True, text=True)
        assert bad.returncode != 0 and f"--state-size {n}" in bad.stderr and "16 tokens" in bad.stderr, bad.stderr

