#!/usr/bin/python3
"""Writes the README of a trained model folder from its training run: the command that retrains it, the data, the
losses and validation metrics at the end (OUT/last.pth's history), steps, wall and CPU time (the run's progress lines),
the reconstruction metrics of the model and of a random-weight model of the same size on the test sequences of
reconstruction_metrics.py, and the SHA-256 of the weights. Every figure is read or measured here.

  model_card.py --run RUN_DIR --log TRAIN_STDOUT --model MODEL_DIR --afg BIN --render BIN [--random-seed 0]
"""

import argparse
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cut3r_torch  # noqa: E402
import families  # noqa: E402
from machine import cpu_model  # noqa: E402
import reconstruction_metrics as rm  # noqa: E402

METRICS = [("ate_over_path", "ATE / path length", 3), ("rotation_deg", "rotation error, max (deg)", 3),
           ("first_rotation_deg", "first camera's rotation (deg)", 3),
           ("abs_rel", "depth abs-rel", 3), ("delta_1_25", "depth δ<1.25", 3),
           ("accuracy", "points accuracy / room", 3), ("completeness", "points completeness / room", 3)]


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


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True, help="train.py's --out folder (last.pth, loss.svg)")
    ap.add_argument("--log", required=True, help="train.py's standard output")
    ap.add_argument("--model", required=True, help="the model folder the README goes into")
    ap.add_argument("--afg", required=True)
    ap.add_argument("--render", required=True)
    ap.add_argument("--random-seed", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    ck = torch.load(os.path.join(a.run, "last.pth"), map_location="cpu")
    args, hist = ck["args"], ck["history"]
    steps, wall, cpu = progress(a.log)
    weights = os.path.join(a.model, "weights.safetensors")
    with open(weights, "rb") as f:
        sha = hashlib.sha256(f.read()).hexdigest()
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
         "## Retrain", "", "```",
         "/usr/bin/python3 train/render_data.py --render build/reference/eval/afg_render_scenes --split train "
         "--out data/train",
         "/usr/bin/python3 train/render_data.py --render build/reference/eval/afg_render_scenes --split val   "
         "--out data/val",
         f"/usr/bin/python3 train/train.py --data data/train --val data/val --out runs/{args['preset']} "
         f"--preset {args['preset']} --steps {args['steps']} --threads {args['threads']} --log-every {args['log_every']} "
         f"--save-every {args['save_every']} --val-every {args['val_every']}",
         "```", "",
         f"Seeded (`--seed {args['seed']}`): the batch of step k depends only on the seed and k; the same command resumes "
         "an interrupted run from `runs/.../last.pth`. Then `cp runs/" + args["preset"] + "/model/* " + a.model.rstrip("/")
         + "/` and `train/model_card.py` writes this file.", "",
         "## Training", "",
         f"- data: {len(families.TRAIN_FAMILIES) * families.TRAIN_PER_FAMILY} sequences of 64 frames at {W}x{H}, "
         f"{families.TRAIN_PER_FAMILY} seeds of each of {len(families.TRAIN_FAMILIES)} renderer families "
         f"(train/families.py; validation: {families.VAL_PER_FAMILY} other seeds of each):",
         *[f"  - {name}: `{keys or '(the defaults: room=7x3x8, boxes=3, spheres=2, path=orbit)'}`, seeds "
           f"{families.seeds('train', i)[0]}-{families.seeds('train', i)[1] - 1}"
           for i, (name, keys) in enumerate(families.TRAIN_FAMILIES)],
         f"- {steps} steps of batch {args['batch']} x {args['frames']}-frame windows (stride 1 or 2), CUT3R's update "
         f"rule inside each window; AdamW lr {args['lr']:g} (warm-up {args['warmup']}, cosine to {args['min_lr']:g})",
         f"- wall time {wall / 3600:.2f} h, {cpu / 3600:.2f} CPU-hours ({args['threads']} torch thread) on "
         f"{cpu_model()}, torch {torch.__version__}",
         f"- losses at the end (mean of the last {args['log_every']} steps): total {train_last['loss']:.4f}, "
         f"confidence-weighted points {train_last['conf']:.4f}, self-view L2 {train_last['self']:.4f}, cross-view L2 "
         f"{train_last['cross']:.4f}, pose {train_last['pose']:.4f}, rgb {train_last['rgb']:.4f}"]
    if val_last:
        v = val_last[1]
        L.append(f"- validation at step {val_last[0]}: loss {v['loss']:.4f}, self {v['self']:.4f}, cross "
                 f"{v['cross']:.4f}, pose {v['pose']:.4f}, depth abs-rel {v['abs_rel']:.4f} (8-frame windows)")
    L += ["- curves: [loss.svg](loss.svg)", "",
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
          "tables and boxes; `train/generalisation.py`)", ""]
    with open(os.path.join(a.model, "README.md"), "w") as f:
        f.write("\n".join(L))
    print("\n".join(L))


if __name__ == "__main__":
    main()
