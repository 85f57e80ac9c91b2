# The experiment matrix of experiments/Snakefile (sequences x rules x reset intervals; lengths are prefixes of one run).
model: models/cut3r-small
afg: build/reference/cli/afg
render: build/reference/eval/afg_render_scenes
out: out/experiments          # runs and ground truth (large, not in the repository)
report: docs/experiments      # RESULTS.md and the SVG figures
# Held-out test sequences (8 per family), seed: renderer keys of its family, two of train/families.py's HELD_OUT families, which no
# training family produces (those: rooms 5-9 x 3-3.4 x 6-10 m, 2-6 boxes, 0-2 tables): 8 boxes and no sphere; a larger
# room with 3 tables and 5 boxes seen by a hand-held camera. At the model's input size. In every 100 frames the camera holds still
# for the last 40: redundant frames, the regime the paper's frame gate is for.
frames: 2000
size: 128x96
sequences:
  3000: boxes=8,spheres=0
  3001: boxes=8,spheres=0
  3002: boxes=8,spheres=0
  3003: boxes=8,spheres=0
  3004: boxes=8,spheres=0
  3005: boxes=8,spheres=0
  3006: boxes=8,spheres=0
  3007: boxes=8,spheres=0
  5300: room=10x3x11,tables=3,path=handheld,boxes=5,spheres=1
  5301: room=10x3x11,tables=3,path=handheld,boxes=5,spheres=1
  5302: room=10x3x11,tables=3,path=handheld,boxes=5,spheres=1
  5303: room=10x3x11,tables=3,path=handheld,boxes=5,spheres=1
  5304: room=10x3x11,tables=3,path=handheld,boxes=5,spheres=1
  5305: room=10x3x11,tables=3,path=handheld,boxes=5,spheres=1
  5306: room=10x3x11,tables=3,path=handheld,boxes=5,spheres=1
  5307: room=10x3x11,tables=3,path=handheld,boxes=5,spheres=1
static_every: 100
static_len: 40
lengths: [100, 300, 1000, 2000]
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
  fixed-0: "fixed:0"          # S never written after frame 0: the state-dependence baseline of every rule
resets: [0, 200]              # reset interval R (0: never); R > 0 runs only the reset_rules
reset_rules: [cut3r, ttt3r, afg-img, afg-pose, fixed-0]
probe:
  frames: 100
  copies: 200
  rules: [ttt3r, afg-img, afg-pose, "and(img,pose)"]
recall:                       # the recall probe (recall_probe.py): state read through the first frames' cameras
  frames: 300                 # streamed prefix of each sequence (static segments at 60-100, 160-200, 260-300)
  every: 10                   # query after every k-th frame
  first: 3                    # the cameras of frames 0 .. n-1
  seeds: [3000, 5300]         # one sequence of each family (runtime)
  rules: [cut3r, ttt3r, afg-img, afg-pose, and]
