# The experiment matrix of experiments/Snakefile (sequences x rules x reset intervals; lengths are prefixes of one run).
model: models/cut3r-small
afg: build/reference/cli/afg
render: build/reference/eval/afg_render_scenes
out: out/experiments          # runs and ground truth (large, not in the repository)
report: docs/experiments      # RESULTS.md and the SVG figures
# Held-out test sequences: a layout family never seen in training (train.py's data: the default boxes=3,spheres=2,
# seeds 0-99), at the model's input size. In every 100 frames the camera holds still for the last 40: redundant frames,
# the regime the paper's frame gate is for.
frames: 2000
size: 128x96
family: boxes=8,spheres=0
seeds: [3000, 3001]
static_every: 100
static_len: 40
lengths: [100, 500, 1000, 2000]
rules:
  cut3r: cut3r
  ttt3r: ttt3r
  afg-img: afg-img
  afg-pose: afg-pose
  or: or(img,pose)
  and: and(img,pose)
  weighted: weighted(img,pose)
  fixed-0.5: fixed:0.5
  ttt3r+memix: ttt3r+memix:patches=16,k=12
  ttsa3r: ttsa3r
resets: [0, 200]              # reset interval R (0: never)
probe:
  frames: 100
  copies: 200
  rules: [ttt3r, afg-img, afg-pose, "and(img,pose)"]
