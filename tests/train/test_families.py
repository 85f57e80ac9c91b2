"""train/families.py, the one table of the shipped model's data: the splits' seeds never overlap (a test sequence
is never a training sequence), no held-out family is a training family, every family's keys render, and
train/render_data.py writes each family's seeds of a split."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "train"))
import families  # noqa: E402

TOOL = os.environ.get("AFG_RENDER_SCENES")


def all_seeds():
    out = {}
    for split in ("train", "val", "test"):
        for f in range(len(families.TRAIN_FAMILIES)):
            out[(split, f)] = set(range(*families.seeds(split, f)))
    for name, _, seeds in families.HELD_OUT:
        out[("held-out", name)] = set(seeds)
    return out


def test_no_seed_is_in_two_splits_or_families():
    groups = all_seeds()
    assert all(groups.values()), "an empty seed range"
    seen = {}
    for key, seeds in groups.items():
        for s in seeds:
            assert s not in seen, f"seed {s} is in {seen.get(s)} and in {key}"
            seen[s] = key
    assert len(groups[("train", 0)]) == families.TRAIN_PER_FAMILY


def test_held_out_families_are_not_training_families():
    train = [families.keys_of(k) for _, k in families.TRAIN_FAMILIES]
    most = {k: max(int(t[k]) for t in train) for k in ("boxes", "tables")}
    rooms = {t["room"] for t in train}
    for name, keys, _ in families.HELD_OUT:
        held = families.keys_of(keys)
        assert held not in train, f"held-out family {name!r} is a training family"
        # something the training families never produce: a count above every training family's, or another room
        assert (int(held["boxes"]) > most["boxes"] or int(held["tables"]) > most["tables"]
                or held["room"] not in rooms), f"held-out family {name!r} has nothing unseen"


def test_room_height_and_suffix():
    assert families.room_height("") == 3.0
    assert families.room_height("boxes=2,room=9x3.4x7,tables=1") == 3.4
    assert families.keys_of("boxes=8")["boxes"] == "8" and families.keys_of("boxes=8")["spheres"] == "2"
    assert families.suffix("") == "" and families.suffix("boxes=8") == ",boxes=8"
    with pytest.raises(ValueError):
        families.seeds("training", 0)


@pytest.mark.skipif(not TOOL, reason="AFG_RENDER_SCENES (the afg_render_scenes binary) is not set")
def test_every_family_renders_and_render_data_writes_each_split(tmp_path):
    for name, keys, seeds in families.HELD_OUT:
        spec = f"synthetic:room,frames=16,size=32x24{families.suffix(keys)}"
        r = subprocess.run([TOOL, "--spec", spec, "--seeds", f"{seeds[0]}:{seeds[0] + 1}", "--out",
                            str(tmp_path / "held")], capture_output=True, text=True)
        assert r.returncode == 0, f"{name}: {r.stderr}"
    r = subprocess.run([sys.executable, os.path.join(ROOT, "train", "render_data.py"), "--render", TOOL, "--split",
                        "val", "--frames", "16", "--size", "32x24", "--out", str(tmp_path / "val")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    want = sorted(f"seed_{s:06d}.safetensors" for f in range(len(families.TRAIN_FAMILIES))
                  for s in range(*families.seeds("val", f)))
    assert sorted(os.listdir(tmp_path / "val")) == want
