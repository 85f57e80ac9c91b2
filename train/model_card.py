#!/usr/bin/python3
"""Writes the README of a trained model folder from its training run: the command that retrains it, the data, the
losses and validation metrics at the end (OUT/last.pth's history), steps, wall and CPU time (the run's progress lines),
the reconstruction metrics of the model and of a random-weight model of the same size on the test sequences of
reconstruction_metrics.py, and the SHA-256 of the weights. Every figure is read or measured here.

  model_card.py --run RUN_DIR --log TRAIN_STDOUT --model MODEL_DIR --afg BIN --render BIN [--random-seed 0]
"""

import argparse
import json
import os
import re
import shutil
import sys
import tempfile

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cut3r_torch  # noqa: E402
import families  # noqa: E402
from machine import cpu_model  # noqa: E402
import reconstruction_metrics as rm  # noqa: E402
import safetensors_np  # noqa: E402

METRICS = [("ate_over_path", "ATE / path length", 3), ("rotation_deg", "rotation error, max (deg)", 3),
           ("first_rotation_deg", "first camera's rotation (deg)", 3),
           ("abs_rel", "depth abs-rel", 3), ("delta_1_25", "depth δ<1.25", 3),
           ("accuracy", "points accuracy / room", 3), ("completeness", "points completeness / room", 3)]

ATTEMPTS_LINK = "[train/results/state-attempts.md](../../train/results/state-attempts.md)"


def progress(log):
    """(steps, wall seconds, CPU seconds) summed over the progress lines of train.py's output (every resumed part)."""
    pat = re.compile(r"^step +(\d+)/\d+ .* ([0-9.]+) steps/s +([0-9.]+) cpu-s/step")
    last, wall, cpu = 0, 0.0, 0.0
    with open(log) as f:
        for line in f:
            m = pat.match(line)
            if m:
                step, rate, cps = int(m.group(1)), float(m.group(2)), float(m.group(3))
                n = step - last if step > last else step
                wall += n / rate
                cpu += n * cps
                last = step
    return last, wall, cpu


# The first stage of the shipped model, as its own card recorded it (commit d401c7c, models/cut3r-small/README.md);
# its run folder is not kept. Later stages are train.py runs whose folders and logs the card reads (--stage).
FIRST_STAGE = dict(
    commit="d401c7c", sha256="656a73dc07c007ee4da4dd1b0b3061a06c9b8b57d2e3fe6959cc3d8c633625a5", steps=2500, batch=2,
    frames=8, wall_h=1.73, cpu_h=1.72, data_frames=64, fps=30,
    command="/usr/bin/python3 train/train.py --data data/train64 --val data/val64 --out runs/stage1 --preset small "
            "--steps 2500 --threads 1 --log-every 20 --save-every 100 --val-every 500")


# Stages 2-5 of the model of commit 11db922, as its card recorded them (their run folders are not kept): each one's
# train.py command (read with train.py's own parser), the steps it ran, its wall and CPU hours, its data (frames,
# fps), and where its exported weights took parameters back from the stage before it (train/graft.py --prefixes).
# --recorded-stages puts them before the --stage and --run stages.
RECORDED_STAGES = [
    dict(command="--data data/train128 --val data/val128 --out runs/stage2 --preset small --steps 2000 --batch 1 "
                 "--frames 12 --frames-schedule 500:16,1200:24 --max-stride 3 --lr 0.0003 --warmup 50 --min-lr 1e-05 "
                 "--stop-after 950 --constant-pose-memory --init runs/stage1/model --threads 1 --log-every 10 "
                 "--save-every 50 --val-every 500 --seed 0", steps=950, wall_h=0.63, cpu_h=0.60, data=(128, 15.0)),
    dict(command="--data data/train128 --val data/val128 --out runs/stage3 --preset small --steps 600 --batch 1 "
                 "--frames 32 --max-stride 4 --lr 0.00015 --warmup 20 --min-lr 1e-05 --stop-after 175 "
                 "--constant-pose-memory --init runs/stage2/model --threads 1 --log-every 10 --save-every 25 "
                 "--val-every 300 --seed 2", steps=175, wall_h=0.34, cpu_h=0.27, data=(128, 15.0)),
    dict(command="--data data/train128 --val data/val128 --out runs/stage4 --preset small --steps 350 --batch 1 "
                 "--frames 40 --max-stride 3 --lr 0.0001 --warmup 10 --min-lr 1e-05 --constant-pose-memory "
                 "--init runs/stage3/model --threads 1 --log-every 10 --save-every 25 --val-every 350 --seed 3",
         steps=350, wall_h=0.69, cpu_h=0.66, data=(128, 15.0)),
    dict(command="--data data/train384 --val data/val384 --out runs/stage5 --preset small --steps 240 --batch 1 "
                 "--frames 40 --chunks 2 --max-stride 2 --lr 3e-05 --warmup 5 --min-lr 1e-05 --stop-after 165 "
                 "--constant-pose-memory --init runs/stage4/model --threads 1 --log-every 5 --save-every 5 "
                 "--val-every 1000 --seed 8", steps=165, wall_h=0.97, cpu_h=0.57, data=(384, 30.0),
         graft="patch_embed.,enc_blocks.,enc_norm."),
]


def recorded_stages():
    """RECORDED_STAGES in the form of the stages read from run folders."""
    import train
    out = []
    for st in RECORDED_STAGES:
        args = vars(train.argument_parser().parse_args(st["command"].split()))
        # stage len(out) + 2 takes its graft back from the stage before it
        graft = (dict(prefixes=st["graft"], take_from=len(out) + 1, share=1.0,
                      why=f"stage {len(out) + 2} alone lost depth on some sequences, and the kept parameters carry it")
                 if st.get("graft") else None)
        out.append({"args": args, "steps": st["steps"], "wall": st["wall_h"] * 3600, "cpu": st["cpu_h"] * 3600,
                    "data": st["data"], "graft": graft})
    return out


def schedule(args):
    items = [(0, args["frames"])]
    if args.get("frames_schedule"):
        items += sorted(tuple(int(v) for v in it.split(":")) for it in args["frames_schedule"].split(","))
    return items


def frames_at_step(args, step):
    return [f for s0, f in schedule(args) if s0 <= step][-1]


def windows_text(args):
    items = schedule(args)
    if len(items) == 1:
        return f"{items[0][1]}-frame windows"
    return "windows of " + ", then ".join(f"{f} frames (from step {s0})" for s0, f in items)


def objective_text(args):
    out = []
    if args.get("metric"):
        out.append("- metric scale: the predictions are divided by the ground truth's scale (CUT3R on metric data), "
                   "so a query camera's ray map in metres and the outputs share one unit")
    if args.get("queries"):
        out.append(f"- {args['queries']} ray-map queries per window (CUT3R's ray-map views): after a random frame t, "
                   "the state is read out (`query`: ray-map encoder, decoder against S, heads; nothing written) by the "
                   "camera of a random frame j <= t and supervised with frame j's points, pose and colours")
    if args.get("constant_pose_memory"):
        out.append("- a constant pose memory: the last layer of each residual branch of the memory's write blocks is "
                   "zero and untrained, so each write returns the memory unchanged and every pose is read from its "
                   "initial value; S is the only path from earlier frames to the outputs")
    if args.get("train_only"):
        out.append("- only the parameters whose names start with "
                   + ", ".join(f"`{p}`" for p in args["train_only"].split(",")) + " trained; every other one keeps "
                   "the value it started from")
    if args.get("relative_rotation"):
        out.append(f"- a loss on the rotation between frames {args['relative_gap']} apart (each camera in the frame of "
                   f"the one before it), weight {args['relative_rotation']:g}")
    if args.get("revisit_share"):
        out.append(f"- a {args['revisit_share']:g} share of the windows turned back half-way or later, coming back the "
                   "way they came (the camera returns to what S has seen)")
    if args.get("state_size"):
        out.append(f"- a state of {args['state_size']} tokens, its initial tokens those of the model it started from, "
                   "each copied to a block of the larger grid")
    if args.get("mem_dropout"):
        out.append(f"- pose-memory dropout {args['mem_dropout']:g}: that share of the windows never writes the pose "
                   "memory, so the pose must come from the state")
    return out


def stage_shapes(st):
    """(frames, fps) of each data folder a stage trained on: its --data, then its --short-data where it had one."""
    return [st["data"]] + ([st["short"]] if st.get("short") else [])


def train_command(args, out, init, data_frames, short_frames=None):
    """The train.py command line of a run's recorded arguments (last.pth's "args"); short_frames: the frame count of
    its --short-data sequences."""
    flags = [f"--preset {args['preset']}", f"--steps {args['steps']}", f"--batch {args['batch']}",
             f"--frames {args['frames']}"]
    for key in ("frames_schedule", "chunks", "burn_in", "burn_in_max", "min_stride", "max_stride", "queries",
                "current_queries", "mem_dropout", "revisit_share", "reverse_share", "relative_rotation", "state_size",
                "ray_heads", "lr", "warmup", "min_lr", "stop_after", "train_only"):
        if key == "min_stride":  # 0 (a repeated frame, with --stride-per-frame) is a value, 1 the default
            written = args.get(key, 1) != 1
        else:
            written = args.get(key) not in (None, 0, 0.0, False, "") and not (key == "chunks" and args[key] == 1)
        if written:
            flags.append(f"--{key.replace('_', '-')} {args[key]}")
    if args.get("relative_rotation"):
        flags.append(f"--relative-gap {args['relative_gap']}")
    if args.get("rule", "cut3r") != "cut3r":
        flags.append(f"--rule {args['rule']}")
    for key in ("metric", "constant_pose_memory", "stride_per_frame"):
        if args.get(key):
            flags.append(f"--{key.replace('_', '-')}")
    if short_frames is not None:
        flags.append(f"--short-data data/train{short_frames} --short-share {args['short_share']:g}")
        for key in ("short_frames", "short_max_stride"):
            if args.get(key) is not None:
                flags.append(f"--{key.replace('_', '-')} {args[key]}")
        if args.get("short_chunks", 1) != 1:
            flags.append(f"--short-chunks {args['short_chunks']}")
    if init:
        flags.append(f"--init {init}")
    flags += [f"--threads {args['threads']}", f"--log-every {args['log_every']}", f"--save-every {args['save_every']}",
              f"--val-every {args['val_every']}", f"--seed {args['seed']}"]
    return (f"/usr/bin/python3 train/train.py --data data/train{data_frames} --val data/val{data_frames} --out {out} "
            + " ".join(flags))


def stride_text(args):
    low, high = args.get("min_stride", 1), args.get("max_stride", 2)
    if args.get("stride_per_frame"):
        return f" (each frame s after the one before, s drawn per frame in [{low}, {high}])"
    return f" (every s-th frame, s in [{low}, {high}])"


def stages_text(stages):
    """One line per training stage: what it ran and what it cost, and the graft that followed it where one did."""
    f = FIRST_STAGE
    out = [f"- stage 1 (the model of commit {f['commit']}): {f['steps']} steps of batch {f['batch']} x {f['frames']}-frame "
           f"windows (stride 1 or 2) on {f['data_frames']}-frame sequences at {f['fps']} fps, {f['wall_h']:.2f} h wall, "
           f"{f['cpu_h']:.2f} CPU-hours"]
    for i, st in enumerate(stages):
        args = st["args"]
        frames, fps = st["data"]
        chunks = args.get("chunks", 1)
        burn = (f"{args.get('burn_in', 0)}-{args['burn_in_max']}" if args.get("burn_in_max") is not None
                else str(args.get("burn_in", 0)))
        out.append(f"- stage {i + 2}: {st['steps']} steps" + (f" (of a {args['steps']}-step schedule, stopped and "
                   "exported)" if st["steps"] < args["steps"] else "")
                   + f", from stage {start_of(stages, i + 2)}'s weights, on "
                   f"{frames}-frame sequences at {fps:g} fps: batch {args['batch']} x "
                   + (f"{chunks} consecutive chunks of {windows_text(args)} (truncated back-propagation through time: "
                      "one update per chunk, the state carried from one chunk to the next)" if chunks > 1
                      else windows_text(args))
                   + stride_text(args)
                   + (f" after {burn} frames without gradients (truncated back-propagation; the window's "
                      "points and poses are supervised in the first of those frames' coordinates)"
                      if burn != "0" else "")
                   + f"; AdamW lr {args['lr']:g} (warm-up {args['warmup']}, cosine to {args['min_lr']:g}); "
                   f"{st['wall'] / 3600:.2f} h wall, {st['cpu'] / 3600:.2f} CPU-hours")
        if st.get("short"):
            k, short_frames = args.get("short_chunks", 1), args.get("short_frames")
            window = (f"{short_frames}-frame window" if short_frames else
                      windows_text(args).replace("windows", "window"))
            what = (f"{k} consecutive chunks of {short_frames or args['frames']} frames" if k > 1 else f"one {window}")
            high = args.get("short_max_stride") or args.get("max_stride", 2)
            out.append(f"  - a {args['short_share']:g} share of the steps: {what} (every s-th frame, s in [1, {high}]) "
                       f"from {st['short'][0]}-frame sequences at {st['short'][1]:g} fps instead (no burn-in)")
        out += ["  " + line for line in objective_text(args)]
        if st.get("graft"):
            out.append(graft_text(i + 2, st["graft"]))
    total_wall = f["wall_h"] + sum(st["wall"] for st in stages) / 3600
    total_cpu = f["cpu_h"] + sum(st["cpu"] for st in stages) / 3600
    out.append(f"- in all: {total_wall:.2f} h wall, {total_cpu:.2f} CPU-hours ({stages[-1]['args']['threads'] if stages else 1} "
               f"torch thread) on {cpu_model()}, torch {torch.__version__}")
    return out


def graft_text(n, graft):
    """The training line of the graft that follows stage n: parameters taken back from an earlier stage (share 1),
    or a weight average with it."""
    k, share = graft["take_from"], graft["share"]
    names = ("the parameters whose names start with " + ", ".join(f"`{p}`" for p in graft["prefixes"].split(","))
             if graft["prefixes"] else "every parameter")
    if share == 1.0 and graft.get("why"):
        return (f"- then {names} taken back from stage {k}'s weights, the rest from stage {n}'s (`train/graft.py`): "
                f"{graft['why']}; the measurements are in {ATTEMPTS_LINK}")
    if share == 1.0:
        return (f"- then {names} taken from stage {k}'s weights, the rest from stage {n}'s (`train/graft.py`); why, "
                f"and the measurements of the stages and of the graft, are in {ATTEMPTS_LINK}")
    return (f"- then {names} averaged, {1 - share:g} of stage {n}'s weights and {share:g} of stage {k}'s "
            f"(`train/graft.py --share {share:g}`, in float64, rounded once); why, and the measurements of the two "
            f"stages and of their average, are in {ATTEMPTS_LINK}")


def stage_numbers(item, option, fields, stages):
    """N:K[:...] of --from, --take and --average: stage N (2 <= N <= the last stage), an earlier stage K (1 <= K < N)
    and the rest of the fields. Raises ValueError with what was expected."""
    parts = item.split(":", len(fields) - 1)
    try:
        if len(parts) != len(fields):
            raise ValueError
        n, k = int(parts[0]), int(parts[1])
    except ValueError:
        raise ValueError(f"{option} {item}: expected {':'.join(fields)}") from None
    if not (2 <= n <= len(stages) + 1 and 1 <= k < n):
        raise ValueError(f"{option} {item}: expected 2 <= N <= {len(stages) + 1} (the stages) and 1 <= K < N")
    return n, k, parts[2:]


def add_average(stages, item):
    """--average N:K:S: stage N's weights are followed by their average with stage K's, (1 - S) and S (every
    parameter). Raises ValueError on a malformed item or stage numbers outside the chain."""
    n, k, (share,) = stage_numbers(item, "--average", ("N", "K", "S"), stages)
    try:
        share = float(share)
    except ValueError:
        raise ValueError(f"--average {item}: expected N:K:S, S a share") from None
    if not 0.0 < share < 1.0:
        raise ValueError(f"--average {item}: expected a share S in (0, 1)")
    if stages[n - 2].get("graft"):
        raise ValueError(f"--average {item}: stage {n} already has a graft")
    stages[n - 2]["graft"] = dict(prefixes="", take_from=k, share=share)


def add_start(stages, item):
    """--from N:K: stage N started from stage K's weights (its graft where it has one), not from stage N - 1's."""
    n, k, _ = stage_numbers(item, "--from", ("N", "K"), stages)
    stages[n - 2]["from"] = k


def add_take(stages, item):
    """--take N:K:PREFIXES: stage N's weights are followed by a graft of the parameters whose names start with
    PREFIXES (train/graft.py --prefixes) from stage K's, the rest kept."""
    n, k, (prefixes,) = stage_numbers(item, "--take", ("N", "K", "PREFIXES"), stages)
    if not prefixes.strip(","):
        raise ValueError(f"--take {item}: expected comma-separated starts of parameter names after N:K:")
    if stages[n - 2].get("graft"):
        raise ValueError(f"--take {item}: stage {n} already has a graft")
    stages[n - 2]["graft"] = dict(prefixes=prefixes, take_from=k, share=1.0)


def start_of(stages, n):
    """The stage whose weights stage n (>= 2) started from: --from's, or the stage before it."""
    return stages[n - 2].get("from", n - 1)


def model_dir(stages, n):
    """The folder stage n (2 = stages[0]; 1 = the first stage) leaves its weights in: its model, or its graft."""
    return f"runs/stage{n}/{'grafted' if n >= 2 and stages[n - 2].get('graft') else 'model'}"


def graft_command(stages, n):
    """train/graft.py's command line: stage n's weights with its graft's share of an earlier stage's."""
    g = stages[n - 2]["graft"]
    return (f"/usr/bin/python3 train/graft.py --model runs/stage{n}/model --take-from {model_dir(stages, g['take_from'])} "
            + (f"--prefixes {g['prefixes']} " if g["prefixes"] else "")
            + (f"--share {g['share']:g} " if g["share"] != 1.0 else "") + f"--out {model_dir(stages, n)}")


def retrain_commands(stages):
    """The card's Retrain block: the data, each stage, and the graft after a stage that has one."""
    render = "/usr/bin/python3 train/render_data.py --render build/reference/eval/afg_render_scenes"
    out = [f"{render} --split train --out data/train64 --frames 64",
           f"{render} --split val   --out data/val64 --frames 64", FIRST_STAGE["command"]]
    rendered = set()
    for i, st in enumerate(stages):
        data_frames, fps = st["data"]
        for n, f in stage_shapes(st):
            if (n, f) not in rendered:
                rendered.add((n, f))
                out += [f"{render} --split train --out data/train{n} --frames {n} --fps {f:g}",
                        f"{render} --split val   --out data/val{n} --frames {n} --fps {f:g}"]
        args = dict(st["args"])
        if st["steps"] < args["steps"]:
            args["stop_after"] = st["steps"]
        out.append(train_command(args, f"runs/stage{i + 2}", model_dir(stages, start_of(stages, i + 2)), data_frames,
                                 st["short"][0] if st.get("short") else None))
        if st["steps"] < args["steps"]:
            out.append(f"/usr/bin/python3 train/train.py --data data/val{data_frames} --out runs/stage{i + 2} "
                       "--export-only")
        if st.get("graft"):
            out.append(graft_command(stages, i + 2))
    return out


def data_shape(args):
    """(frames, fps) of a stage's training sequences, from the header of its data folder's first file (the frame
    count and the renderer's spec: fps=, 30 where the spec leaves it out); --data-fps where the folder is gone."""
    files = sorted(f for f in os.listdir(args["data"]) if f.endswith(".safetensors")) if os.path.isdir(
        args["data"]) else []
    if not files:
        return 64, float(args.get("data_fps", 30))
    meta = safetensors_np.metadata(os.path.join(args["data"], files[0]))
    keys = dict(kv.split("=", 1) for kv in meta.get("spec", "").split(",") if "=" in kv)
    return int(meta["frames"]), float(keys.get("fps", 30))


STATE_HEADING = "## What the state carries (train/diagnose.py)"


def state_section(model_dir, ray_encoder_trained=False):
    """The diagnosis table (train/diagnose.py's DIAGNOSIS.md beside the card) and what it shows: which path carries
    what the model knows of earlier frames, read off the table's medians."""
    path = os.path.join(model_dir, "DIAGNOSIS.md")
    if not os.path.exists(path):
        return []
    with open(path) as f:
        table = f.read().strip()
    with open(os.path.splitext(path)[0] + ".json") as f:
        res = json.load(f)["results"]

    def med(T, ab, key="ate"):
        return float(np.median([r[key] for r in res[T][ab]]))
    L = [STATE_HEADING, "",
         "Each run is the normal recurrent run with one path cut: S never written after frame 0 (`fixed:0`), S reset "
         "to its initial value before every frame, the pose memory never written, or both. A path that carries what "
         "the model knows of earlier frames makes the outputs worse when it is cut.", "", table, ""]
    for T in res:
        n = med(T, "normal")
        L.append(f"- {T} frames: ATE with S never written {med(T, 'S frozen') / n:.2f}x, with S reset every frame "
                 f"{med(T, 'S reset') / n:.2f}x, with the pose memory never written {med(T, 'mem frozen') / n:.2f}x, "
                 f"both {med(T, 'S reset + mem frozen') / n:.2f}x the normal run's"
                 + (f"; a random-weight model {med(T, 'random weights') / n:.2f}x" if "random weights" in res[T] else ""))
    frozen = {T: med(T, "S frozen") / med(T, "normal") for T in res}
    reset = {T: med(T, "S reset") / med(T, "normal") for T in res}
    mem = {T: med(T, "mem frozen") / med(T, "normal") for T in res}
    first = next(iter(res))
    if min(frozen[first], reset[first]) >= 1.5:
        L += ["", f"What it shows: at {first} frames, cutting S makes the ATE {frozen[first]:.2f}x (never written) and "
              f"{reset[first]:.2f}x (reset every frame) the normal run's; cutting the pose memory "
              f"{mem[first]:.2f}x. S carries what this model knows of earlier frames, so the gates act on a variable "
              "its outputs read. Why: its pose memory is constant (see Training), so the pose of a frame relative to "
              "the first one, and with it every point in the first frame's coordinates, can only come from S. The "
              "earliest model (trained with a pose memory that is written every frame, on 8-frame windows) "
              "met every loss through that memory and left S unused; the attempts that kept the memory are in "
              f"{ATTEMPTS_LINK}."]
        lost = [T for T in res if "random weights" in res[T] and med(T, "normal") > 0.9 * med(T, "random weights")]
        if lost:
            T = lost[0]
            L[-1] += (f" Its limit: at {T} frames its trajectory is no better than a random-weight model's (ATE / path "
                      f"{med(T, 'normal'):.3g} against {med(T, 'random weights'):.3g}), though its world points are "
                      f"still {med(T, 'S frozen', 'world') / med(T, 'normal', 'world'):.2f}x worse with S never "
                      "written.")
            if "turn" in res[T]["normal"][0]:
                L[-1] += (f" Where it fails: over {T} frames the camera turns up to {med(T, 'normal', 'turn_true'):.0f}° "
                          f"from the first one, and the largest turn the model states is {med(T, 'normal', 'turn'):.0f}°"
                          " (medians). A pose is stated in the first frame's coordinates, and the model states no "
                          f"turn much beyond those of its training windows ({ATTEMPTS_LINK}, \"How far a window "
                          "turns\").")
    else:
        worst = max(max(frozen.values()), max(reset.values()))
        L += ["", f"What it shows: cutting S changes the ATE by at most {worst:.2f}x at any length, cutting the pose "
              f"memory {mem[first]:.2f}x at {first} frames. The pose memory carries what this model knows of "
              "earlier frames; S carries nothing its outputs read, so every gate acts on a variable they ignore. Why: "
              "it was trained on 8-frame windows (stride 1-2) in which the pose memory, written every frame with the "
              "frame's feature and pose, already holds every earlier frame, and every loss (points of each frame in "
              "the first frame's coordinates, poses, colours) is met through it; nothing asked the model to read S, "
              "and nothing supervised frames beyond the window's 8. Two attempts to train it to use S (ray-map "
              "queries of the state, pose-memory dropout, longer windows, truncated back-propagation) are in "
              f"{ATTEMPTS_LINK}."]
    if not ray_encoder_trained:
        L += ["", "Its ray-map encoder was never trained (train.py trains it only with `--queries`); config.json gives it "
              "4 heads (upstream's 16 would make its head dim 6 at width 96, which RoPE2D cannot rotate). `afg query` "
              "runs on it, but its views say nothing of the state."]
    return L + [""]


def update_state_section(model_dir):
    """Replaces (or appends) the state section of an existing card from DIAGNOSIS.md; the rest stays as it is."""
    card = os.path.join(model_dir, "README.md")
    with open(card) as f:
        text = f.read()
    section = "\n".join(state_section(model_dir))
    if STATE_HEADING in text:
        head, rest = text.split(STATE_HEADING, 1)
        tail = rest[rest.find("\n## "):] if "\n## " in rest else ""
        text = head + section + "\n" + tail.lstrip("\n") if tail else head + section
    else:
        files = text.find("\n## Files")
        text = (text[:files + 1] + section + "\n" + text[files + 1:]) if files >= 0 else text + "\n" + section
    with open(card + ".tmp", "w") as f:
        f.write(text)
    os.replace(card + ".tmp", card)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", help="train.py's --out folder (last.pth, loss.svg)")
    ap.add_argument("--log", help="train.py's standard output")
    ap.add_argument("--model", required=True, help="the model folder the README goes into")
    ap.add_argument("--afg")
    ap.add_argument("--render")
    ap.add_argument("--random-seed", type=int, default=0)
    ap.add_argument("--data-fps", type=float, default=30.0, help="the frame rate the training data was rendered at "
                    "(render_data.py --fps)")
    ap.add_argument("--stage", action="append", default=[], metavar="RUN_DIR:LOG",
                    help="an earlier train.py stage (its --out folder and standard output), in order; --run is the "
                    "last stage")
    ap.add_argument("--recorded-stages", action="store_true",
                    help="stages 2-5 of the model of commit 11db922 (RECORDED_STAGES: their run folders are not kept) "
                    "come before the --stage and --run stages")
    ap.add_argument("--graft", metavar="PREFIXES",
                    help="the model folder holds --run's weights with these parameters (train/graft.py --prefixes) "
                    "taken from the stage before it")
    ap.add_argument("--average", action="append", default=[], metavar="N:K:S",
                    help="stage N's weights were averaged with stage K's before the next stage: (1 - S) of stage N's "
                    "and S of stage K's (train/graft.py --share S); stage 1 is the first stage, the recorded stages "
                    "and the --stage stages follow in order")
    ap.add_argument("--from", dest="starts", action="append", default=[], metavar="N:K",
                    help="stage N started from stage K's weights (its graft where it has one), not from the stage "
                    "before it")
    ap.add_argument("--take", action="append", default=[], metavar="N:K:PREFIXES",
                    help="stage N's weights were followed by these parameters (train/graft.py --prefixes) taken from "
                    "stage K's, the rest kept, before the next stage")
    ap.add_argument("--state-section-only", action="store_true",
                    help="only rewrite the card's state section from MODEL/DIAGNOSIS.md (train/diagnose.py)")
    a = ap.parse_args()
    if a.state_section_only:
        update_state_section(a.model)
        return
    if not (a.run and a.log and a.afg and a.render):
        ap.error("--run, --log, --afg and --render are needed to write the whole card")
    torch.set_num_threads(1)
    stages = recorded_stages() if a.recorded_stages else []
    for item in a.stage + [f"{a.run}:{a.log}"]:
        run_dir, log = item.split(":", 1)
        sck = torch.load(os.path.join(run_dir, "last.pth"), map_location="cpu")
        n, w, c = progress(log)
        st_args = dict(sck["args"], data_fps=a.data_fps)
        short = data_shape({"data": st_args["short_data"], "data_fps": a.data_fps}) if st_args.get("short_data") else None
        stages.append({"args": st_args, "steps": sck["step"], "wall": w, "cpu": c, "data": data_shape(st_args),
                       "short": short})
    takes = a.take + ([f"{len(stages) + 1}:{len(stages)}:{a.graft}"] if a.graft else [])  # --graft: the last stage
    for add, items in ((add_start, a.starts), (add_take, takes), (add_average, a.average)):
        for item in items:
            try:
                add(stages, item)
            except ValueError as e:
                ap.error(str(e))
    ck = torch.load(os.path.join(a.run, "last.pth"), map_location="cpu")
    args, hist = dict(ck["args"]), ck["history"]
    args["data_fps"] = a.data_fps
    steps, wall, cpu = progress(a.log)
    weights = os.path.join(a.model, "weights.safetensors")
    sha = safetensors_np.sha256(weights)
    shapes = {}  # (frames, fps) -> the stages trained on it
    for i, st in enumerate(stages):
        for shape in stage_shapes(st):
            shapes.setdefault(shape, []).append(i + 2)
    with open(os.path.join(a.model, "config.json")) as f:
        cfg = json.load(f)["model"]
    H, W = cfg["img_size_ctor"]
    n_params = sum(p.numel() for p in cut3r_torch.CUT3R(ck["config"]).parameters())
    shutil.copy(os.path.join(a.run, "loss.svg"), os.path.join(a.model, "loss.svg"))

    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        rand = rm.random_model_folder(tmp, args["preset"], a.random_seed, (H, W))
        for family, seed, suffix in rm.SEQUENCES:
            rows[(family, seed)] = (rm.evaluate(a.afg, a.render, a.model, suffix, seed, tmp),
                                    rm.evaluate(a.afg, a.render, rand, suffix, seed, tmp))

    train_last = hist["train"][-1][1]
    val_last = hist["val"][-1] if hist["val"] else None
    L = [f"# {os.path.basename(os.path.abspath(a.model))}: a small CUT3R trained on the project's synthetic scenes", "",
         f"A CUT3R (ARCroco3DStereo layout, linear head; `train.py --preset {args['preset']}`: encoder "
         f"{cfg['enc_embed_dim']}/{cfg['enc_depth']}/{cfg['enc_num_heads']}, decoder {cfg['dec_embed_dim']}/"
         f"{cfg['dec_depth']}/{cfg['dec_num_heads']} (width/depth/heads), {cfg['state_size']} state tokens, "
         f"{cfg['local_mem_size']} memory slots, patch {cfg['patch_size']}; {n_params:,} parameters) trained by "
         f"`train/train.py` with CUT3R's losses on `afg_render_scenes` sequences, input {W}x{H} (config.json's "
         f"`img_size_ctor`: `afg run --model` and `afg probe --model` run at that size without `--size`). It "
         "reconstructs synthetic rooms; it has never seen a real image.", "",
         "## Retrain", "", "```", *retrain_commands(stages), "```", "",
         "Seeded (`--seed`): the batch of step k depends only on the seed and k; the same command resumes "
         f"an interrupted run from `runs/.../last.pth`. Then `cp {model_dir(stages, len(stages) + 1)}/* "
         + a.model.rstrip("/") + "/` and `train/model_card.py` writes this file.", "",
         "## Training", "",
         *stages_text(stages),
         f"- data of stages 2-{len(stages) + 1}: {len(families.TRAIN_FAMILIES) * families.TRAIN_PER_FAMILY} sequences "
         "of " + " and of ".join(f"{n} frames ({fps:g} fps; stage{'s' if len(st) > 1 else ''} "
                                 f"{st[0] if len(st) == 1 else f'{st[0]}-{st[-1]}'})" for (n, fps), st in shapes.items())
         + f" at {W}x{H}, "
         f"{families.TRAIN_PER_FAMILY} seeds of each of {len(families.TRAIN_FAMILIES)} renderer families "
         f"(train/families.py; validation: {families.VAL_PER_FAMILY} other seeds of each):",
         *[f"  - {name}: `{keys or '(the defaults: room=7x3x8, boxes=3, spheres=2, path=orbit)'}`, seeds "
           f"{families.seeds('train', i)[0]}-{families.seeds('train', i)[1] - 1}"
           for i, (name, keys) in enumerate(families.TRAIN_FAMILIES)],
         "- CUT3R's update rule inside each window (S_t = Ŝ_t), as CUT3R trains",
         f"- losses at the end (mean of the last {args['log_every']} steps): total {train_last['loss']:.4f}, "
         f"confidence-weighted points {train_last['conf']:.4f}, self-view L2 {train_last['self']:.4f}, cross-view L2 "
         f"{train_last['cross']:.4f}, pose {train_last['pose']:.4f}, rgb {train_last['rgb']:.4f}"]
    if val_last:
        v = val_last[1]
        L.append(f"- validation at step {val_last[0]}: loss {v['loss']:.4f}, self {v['self']:.4f}, cross "
                 f"{v['cross']:.4f}, pose {v['pose']:.4f}, depth abs-rel {v['abs_rel']:.4f} (the first "
                 f"{frames_at_step(args, val_last[0] - 1)} frames of each validation sequence)")
    L += ["- curves: [loss.svg](loss.svg)", ""]
    L += state_section(a.model, bool(args.get("queries")))
    L += ["",
          "## Reconstruction (measured by train/model_card.py; bounds in tests/train/test_trained_model.py)", "",
          f"`afg run --rule cut3r` on {rm.T}-frame sequences at {W}x{H}: one unseen seed of each training family, "
          f"three of a layout family never seen in training (`{families.HELD_OUT[0][1]}`), against the renderer's "
          "ground truth (train/reconstruction_metrics.py says how each is measured). Each cell: this model / a random-weight "
          f"model of the same size (train.py's initialisation, seed {a.random_seed}).", "",
          "| sequence | " + " | ".join(t for _, t, _ in METRICS) + " |", "|---|" + "---:|" * len(METRICS)]
    for (family, seed), (mine, rnd) in rows.items():
        L.append(f"| {family} {seed} | " + " | ".join(f"{mine[k]:.{d}g} / {rnd[k]:.{d}g}" for k, _, d in METRICS) + " |")
    worst = {k: max(r[0][k] for r in rows.values()) if k != "delta_1_25" else min(r[0][k] for r in rows.values())
             for k, _, _ in METRICS}
    L += [f"| worst of the {len(rows)} (this model) | " + " | ".join(f"{worst[k]:.{d}g}" for k, _, d in METRICS) + " |", "",
          "## Files", "",
          f"- `config.json`, `weights.safetensors` ({os.path.getsize(weights) / 1e6:.1f} MB, float32), "
          f"SHA-256 `{sha}`",
          "- `loss.svg`: training and validation curves",
          "- `GENERALISATION.md`: the same metrics on renderer families it never saw (larger and narrower rooms, more "
          "tables and boxes), and on the same families at 120 frames the long-sequence measures of the state tests "
          "(`train/generalisation.py`)", ""]
    with open(os.path.join(a.model, "README.md"), "w") as f:
        f.write("\n".join(L))
    print("\n".join(L))


if __name__ == "__main__":
    main()
