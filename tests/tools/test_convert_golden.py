"""The converter on real torch.save files: the golden checkpoints (zip and legacy) and repacked variants of them
(one shared storage with offsets, transposed / channels-last strides, compressed members, other folder names) must
give weights bitwise equal to the golden weights.safetensors and the golden config's "model" section."""

import collections
import json
import os
import struct
import tempfile
import unittest
import zipfile

import common
import torch_writer as tw
from common import GOLDEN, NOT_REPRODUCIBLE


class GoldenCheckpoints(unittest.TestCase):
    def convert_and_compare(self, ckpt, golden_dir, *extra):
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "model")
            r = common.run_converter(ckpt, "--out", out, *extra)
            self.assertEqual(r.returncode, 0, r.stderr)
            self.assertIn("tensors:", r.stdout)
            self.assertEqual(sorted(os.listdir(out)), ["config.json", "weights.safetensors"])
            got = common.read_tensors(os.path.join(out, "weights.safetensors"))
            want = common.read_tensors(os.path.join(golden_dir, "weights.safetensors"))
            self.assertEqual([g[0] for g in got], [w[0] for w in want], "names and order")
            for g, w in zip(got, want):
                self.assertEqual(g[1:3], w[1:3], f"dtype/shape of {g[0]}")
                self.assertTrue(g[3] == w[3], f"bytes of {g[0]} differ")
            with open(os.path.join(out, "config.json")) as f:
                text = f.read()
            config = json.loads(text, parse_constant=lambda c: self.fail(f"non-JSON constant {c}"))
            with open(os.path.join(golden_dir, "config.json")) as f:
                golden = json.load(f)
            diffs = common.diff_json(config["model"], golden["model"])
            unexpected = [d for d in diffs if d[0] not in NOT_REPRODUCIBLE]
            self.assertEqual(unexpected, [], "config.json model section differs from the golden one")
            self.assertEqual(config["weights"]["state_dict_entries"], golden["weights"]["state_dict_entries"])
            self.assertEqual(config["weights"]["unique_parameters"], golden["weights"]["unique_parameters"])
            self.assertEqual(config["source"]["constructor"], golden["source"]["constructor"])
            self.assertEqual(config["files"]["weights.safetensors"],
                             os.path.getsize(os.path.join(out, "weights.safetensors")))
            return config, got

    def test_linear_zip(self):
        config, _ = self.convert_and_compare(*GOLDEN["linear"])
        self.assertEqual(config["source"]["format"], "zip")
        self.assertEqual(config["weights"]["shared_storage_entries"], 0)

    def test_linear_legacy(self):
        config, _ = self.convert_and_compare(*GOLDEN["linear_legacy"])
        self.assertEqual(config["source"]["format"], "legacy")

    def test_dpt_zip_with_shared_storages(self):
        config, got = self.convert_and_compare(*GOLDEN["dpt"])
        self.assertEqual(config["weights"]["shared_storage_entries"], 12)
        tensors = {n: b for n, _, _, b in got}
        for head in ("dpt_self", "dpt_cross", "dpt_rgb"):
            for i in range(4):
                a = tensors[f"downstream_head.{head}.scratch.layer{i + 1}_rn.weight"]
                b = tensors[f"downstream_head.{head}.scratch.layer_rn.{i}.weight"]
                self.assertEqual(a, b)
                self.assertGreater(len(a), 0)

    def test_not_reproducible_keys_are_only_notes(self):
        # The allowance above covers one free-text key, present only in the DPT set.
        self.assertEqual(list(NOT_REPRODUCIBLE), ["dpt_head.note"])


def _transpose_2d(data, rows, cols, fmt="f"):
    vals = struct.unpack(f"<{rows * cols}{fmt}", data)
    return struct.pack(f"<{rows * cols}{fmt}", *[vals[i * cols + j] for j in range(cols) for i in range(rows)])


def _channels_last(data, shape):
    o, i, kh, kw = shape
    vals = struct.unpack(f"<{o * i * kh * kw}f", data)
    out = [0.0] * len(vals)
    for a in range(o):
        for b in range(i):
            for c in range(kh):
                for d in range(kw):
                    out[((a * kh + c) * kw + d) * i + b] = vals[((a * i + b) * kh + c) * kw + d]
    return struct.pack(f"<{len(vals)}f", *out)


def repacked_state(golden_dir):
    """The golden weights as a checkpoint with unusual layouts: everything in one storage at increasing offsets
    (with gaps), every 2-D weight stored transposed (stride (1, rows)), every 4-D conv weight channels-last, the DPT
    duplicates sharing their twin's bytes, and the model saved under a 'module.' prefix (DataParallel)."""
    tensors = common.read_tensors(os.path.join(golden_dir, "weights.safetensors"))
    blob = bytearray()
    layouts = []
    placed = {}
    for name, dtype, shape, data in tensors:
        assert dtype == "F32"
        if ".scratch.layer" in name and (data, shape) in placed:  # the DPT duplicates share their twin's storage
            layouts.append((name,) + placed[(data, shape)])
            continue
        blob += b"\0" * 12  # a gap of 3 elements before every tensor
        offset = len(blob) // 4
        if len(shape) == 2 and shape[0] > 1 and shape[1] > 1:
            blob += _transpose_2d(data, shape[0], shape[1])
            layouts.append((name, offset, shape, (1, shape[0])))
        elif len(shape) == 4 and shape[1] > 1 and shape[2] * shape[3] > 1:
            o, i, kh, kw = shape
            blob += _channels_last(data, shape)
            layouts.append((name, offset, shape, (kh * kw * i, 1, kw * i, i)))
        else:
            blob += data
            layouts.append((name, offset, shape, None))
        placed[(data, shape)] = layouts[-1][1:]
    storage = tw.Storage("0", "F32", bytes(blob))
    model = collections.OrderedDict()
    for name, offset, shape, stride in layouts:
        model["module." + name] = tw.Tensor(storage, offset, shape, stride)
    return model


class RepackedCheckpoints(unittest.TestCase):
    """Strided and offset storages, compressed members, plain-dict args, other archive names."""

    def _convert(self, path, golden_dir):
        GoldenCheckpoints.convert_and_compare(self, path, golden_dir)

    def test_one_storage_strided_zip(self):
        golden_dir = GOLDEN["linear"][1]
        obj = {"model": repacked_state(golden_dir), "args": {"model": common.golden_constructor(golden_dir)},
               "epoch": 3}
        with tempfile.TemporaryDirectory() as tmp:
            p = os.path.join(tmp, "repacked.pth")
            tw.write_zip(p, obj, folder="some other name-1")
            self._convert(p, golden_dir)

    def test_one_storage_strided_legacy(self):
        golden_dir = GOLDEN["linear"][1]
        obj = {"model": repacked_state(golden_dir), "args": {"model": common.golden_constructor(golden_dir)}}
        with tempfile.TemporaryDirectory() as tmp:
            p = os.path.join(tmp, "repacked_legacy.pth")
            tw.write_legacy(p, obj)
            self._convert(p, golden_dir)

    def test_compressed_members_and_small_chunks(self):
        golden_dir = GOLDEN["dpt"][1]
        obj = {"model": repacked_state(golden_dir), "args": {"model": common.golden_constructor(golden_dir)}}
        with tempfile.TemporaryDirectory() as tmp:
            p = os.path.join(tmp, "deflated.pth")
            tw.write_zip(p, obj, compression=zipfile.ZIP_DEFLATED)
            GoldenCheckpoints.convert_and_compare(self, p, golden_dir, "--chunk-mib", "1")

    def test_args_as_argparse_namespace(self):
        import argparse
        golden_dir = GOLDEN["linear"][1]
        obj = {"model": repacked_state(golden_dir),
               "args": argparse.Namespace(model=common.golden_constructor(golden_dir), lr=1e-4)}
        with tempfile.TemporaryDirectory() as tmp:
            p = os.path.join(tmp, "namespace.pth")
            tw.write_zip(p, obj)
            self._convert(p, golden_dir)

    def test_torch2_members_are_accepted(self):
        golden_dir = GOLDEN["linear"][1]
        obj = {"model": repacked_state(golden_dir), "args": {"model": common.golden_constructor(golden_dir)}}
        with tempfile.TemporaryDirectory() as tmp:
            p = os.path.join(tmp, "torch2.pth")
            tw.write_zip(p, obj, byteorder="little",
                         extra_members={"archive/.data/serialization_id": "1234567890"})
            self._convert(p, golden_dir)


if __name__ == "__main__":
    unittest.main()
