"""The renderer families the shipped model is trained on, validated and tested with: one table, read by the data
script (train/render_data.py), the model card, the generalisation table and the reconstruction tests.

A family is a set of afg_render_scenes keys (reference/eval/synthetic.hpp) and a disjoint range of seeds per split:

  train       seeds FAMILY*100 + [0, 20)        the training data (train/render_data.py --split train)
  val         seeds 1000 + FAMILY*10 + [0, 2)   validation during training (--split val)
  test        seeds 2000 + FAMILY*10 + [0, 1)   unseen sequences of the training families (model card, tests)

The training families vary what the renderer can vary: room size and proportions (5-9 m wide, 6-10 m deep, 3-3.4 m
high), how many boxes (2-6), spheres (0-3) and tables (0-2) stand in it, the camera path (the smooth orbit or the
hand-held one: varying speed, shake) and a static segment. HELD_OUT lists families whose layout no training family
produces: more boxes than any (8, no sphere), more tables (3-4), rooms larger or narrower than any (10x3x11, 12x3.5x13,
4x3x12), and all of it at once; their seeds (3000 and up) are disjoint from every split above.
"""

# (name, renderer keys without the leading comma)
TRAIN_FAMILIES = [
    ("default room", ""),  # 7x3x8 m, 3 boxes, 2 spheres, orbit: the renderer's defaults
    ("small room, table, hand-held", "room=5x3x6,boxes=4,spheres=1,tables=1,path=handheld"),
    ("wide room, two tables, a pause", "room=9x3.4x7,boxes=2,spheres=3,tables=2,static=6:12"),
    ("deep room, hand-held", "room=6x3.2x10,boxes=5,spheres=0,tables=1,path=handheld"),
    ("crowded room, hand-held", "room=8x3x6,boxes=6,spheres=2,path=handheld"),
]
TRAIN_PER_FAMILY, VAL_PER_FAMILY, TEST_PER_FAMILY = 20, 2, 1

# (name, renderer keys, seeds): never produced by a training family
HELD_OUT = [
    ("8 boxes, no sphere", "boxes=8,spheres=0", (3000, 3001, 3002)),
    ("larger room 10x3x11 m, 3 tables, hand-held", "room=10x3x11,tables=3,path=handheld,boxes=5,spheres=1",
     (5300, 5301)),
    ("much larger room 12x3.5x13 m", "room=12x3.5x13", (5400, 5401)),
    ("narrow room 4x3x12 m, 4 tables", "room=4x3x12,tables=4,boxes=2,spheres=1", (5500, 5501)),
]


def seeds(split, family):
    """The seed range [a, b) of a training family's split."""
    if split == "train":
        return family * 100, family * 100 + TRAIN_PER_FAMILY
    if split == "val":
        return 1000 + family * 10, 1000 + family * 10 + VAL_PER_FAMILY
    if split == "test":
        return 2000 + family * 10, 2000 + family * 10 + TEST_PER_FAMILY
    raise ValueError(f"unknown split {split!r}: expected train, val or test")


# The renderer's defaults of the keys a family sets (reference/eval/synthetic.hpp)
RENDERER_DEFAULTS = {"room": "7x3x8", "boxes": "3", "spheres": "2", "tables": "0", "path": "orbit"}


def keys_of(keys):
    """A family's keys as a dict, the renderer's defaults filled in for those it leaves out."""
    out = dict(RENDERER_DEFAULTS)
    out.update(kv.split("=", 1) for kv in keys.split(",") if kv)
    return out


def room_height(keys):
    """The room's height in metres from a family's keys."""
    return float(keys_of(keys)["room"].split("x")[1])


def suffix(keys):
    """Keys as appended to a spec: ',k=v,...' (empty for the defaults)."""
    return f",{keys}" if keys else ""
