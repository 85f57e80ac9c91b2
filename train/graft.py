#!/usr/bin/python3
"""Grafts parameters of one model folder onto another of the same architecture:

  W_out[name] = (1 − s) · W_model[name] + s · W_from[name]   where name starts with one of --prefixes
  W_out[name] = W_model[name]                                for every other parameter

with s = --share; no --prefixes: every name. s = 1 (the default) takes the parameters as they are, bit for bit;
0 < s < 1 averages the two models' weights (in float64, rounded once to the weights' type). config.json and the
weights file's metadata come from --model. The shipped model's last stage uses it to keep the encoder of the stage
before its state fine-tune (train/model_card.py --graft says why, with the measurements).
"""
import argparse
import json
import os
import shutil
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import safetensors_np  # noqa: E402

WEIGHTS = "weights.safetensors"


def model_of(config_path):
    with open(config_path) as f:
        return json.load(f)["model"]


def graft(model, take_from, prefixes, out, share=1.0):
    """Writes out/ (config.json, weights.safetensors) -> the names taken from take_from (every name where prefixes is
    empty), each at the share share. Raises ValueError where the two folders are not the same architecture, a prefix
    names no parameter, or the share is outside (0, 1]."""
    if not 0.0 < share <= 1.0:
        raise ValueError(f"--share {share}: expected a share in (0, 1] of the --take-from weights")
    cfg, cfg_from = (model_of(os.path.join(d, "config.json")) for d in (model, take_from))
    if cfg != cfg_from:
        diff = sorted(k for k in set(cfg) | set(cfg_from) if cfg.get(k) != cfg_from.get(k))
        raise ValueError(f"{model} and {take_from}: config.json differs in {', '.join(diff)}; expected one architecture")
    w = safetensors_np.read(os.path.join(model, WEIGHTS))
    w_from = safetensors_np.read(os.path.join(take_from, WEIGHTS))
    if w.keys() != w_from.keys():
        raise ValueError(f"{model} and {take_from}: the weights name different parameters "
                         f"({len(set(w) ^ set(w_from))} names in only one of them)")
    for p in prefixes:
        if not any(name.startswith(p) for name in w):
            raise ValueError(f"--prefixes {p}: no parameter of {model} starts with it (expected the start of a "
                             "weights name, e.g. enc_blocks.)")
    taken = [name for name in w if not prefixes or name.startswith(tuple(prefixes))]
    for name in taken:
        if w[name].shape != w_from[name].shape or w[name].dtype != w_from[name].dtype:
            raise ValueError(f"{name}: {w_from[name].dtype} {w_from[name].shape} in {take_from}, {w[name].dtype} "
                             f"{w[name].shape} in {model}")
        if share < 1.0 and not np.issubdtype(w[name].dtype, np.floating):
            raise ValueError(f"{name}: {w[name].dtype} weights cannot be averaged (--share {share})")
        w[name] = w_from[name] if share == 1.0 else \
            ((1.0 - share) * w[name].astype(np.float64) + share * w_from[name].astype(np.float64)).astype(w[name].dtype)
    os.makedirs(out, exist_ok=True)
    safetensors_np.write(os.path.join(out, WEIGHTS + ".tmp"), w, safetensors_np.metadata(os.path.join(model, WEIGHTS)))
    os.replace(os.path.join(out, WEIGHTS + ".tmp"), os.path.join(out, WEIGHTS))
    shutil.copy(os.path.join(model, "config.json"), os.path.join(out, "config.json"))
    return taken


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help="model folder (config.json, weights.safetensors) to graft onto")
    ap.add_argument("--take-from", required=True, help="model folder the grafted parameters come from")
    ap.add_argument("--prefixes", default="", help="comma-separated starts of weights names, e.g. "
                    "patch_embed.,enc_blocks.,enc_norm. (default: every parameter)")
    ap.add_argument("--share", type=float, default=1.0, help="share s of the --take-from weights in each grafted "
                    "parameter: (1 - s) W_model + s W_from (default 1: taken as they are)")
    ap.add_argument("--out", required=True, help="output model folder")
    a = ap.parse_args(argv)
    try:
        taken = graft(a.model, a.take_from, [p for p in a.prefixes.split(",") if p], a.out, a.share)
    except (ValueError, OSError, safetensors_np.SafetensorsError) as e:
        raise SystemExit(f"graft.py: {e}")
    print(f"wrote {a.out}: {len(taken)} tensors from {a.take_from}" + (f" at a share of {a.share:g}" if a.share < 1
          else "") + f", the rest from {a.model}")


if __name__ == "__main__":
    main()
