"""Unit tests of the converter's parts: the constructor-string parser, the config built from shapes (golden and the
released CUT3R sizes), the cross-checks, the float conversions and --dtype, the unpickler's stand-ins."""

import json
import math
import os
import struct
import tempfile
import unittest

import common
import cut3r_config
import cut3r_shapes
import safetensors_out
import torch_checkpoint
from common import GOLDEN
from cut3r_config import ConfigError

# The released CUT3R constructor strings (CUT3R/CUT3R config/dpt_512_vary_4_64.yaml and linear_224_fixed_16.yaml).
RELEASED_512_DPT = ("ARCroco3DStereo(ARCroco3DStereoConfig(freeze='encoder', state_size=768, state_pe='2d', "
                    "pos_embed='RoPE100', rgb_head=True, pose_head=True, patch_embed_cls='ManyAR_PatchEmbed', "
                    "img_size=(512, 512), head_type='dpt', output_mode='pts3d+pose', depth_mode=('exp', -inf, inf), "
                    "conf_mode=('exp', 1, inf), pose_mode=('exp', -inf, inf), enc_embed_dim=1024, enc_depth=24, "
                    "enc_num_heads=16, dec_embed_dim=768, dec_depth=12, dec_num_heads=12, landscape_only=False))")
RELEASED_224_LINEAR = ("ARCroco3DStereo(ARCroco3DStereoConfig(freeze='encoder', state_size=768, state_pe='2d', "
                       "pos_embed='RoPE100', rgb_head=True, pose_head=True,  img_size=(224, 224), head_type='linear', "
                       "output_mode='pts3d+pose', depth_mode=('exp', -inf, inf), conf_mode=('exp', 1, inf), "
                       "pose_mode=('exp', -inf, inf), enc_embed_dim=1024, enc_depth=24, enc_num_heads=16, "
                       "dec_embed_dim=768, dec_depth=12, dec_num_heads=12))")

# Parameter count of CUT3R-512 measured with the PyTorch model (tests/data/golden_perf.md).
CUT3R_512_PARAMETERS = 793307858


def golden_shapes(which):
    return {n: s for n, _, s, _ in common.read_tensors(os.path.join(GOLDEN[which][1], "weights.safetensors"))}


def golden_model(which):
    with open(os.path.join(GOLDEN[which][1], "config.json")) as f:
        return json.load(f)["model"]


class ConstructorParser(unittest.TestCase):
    def test_golden_strings(self):
        kw = cut3r_config.parse_constructor(common.golden_constructor(GOLDEN["linear"][1]))
        self.assertEqual(kw["state_size"], 16)
        self.assertEqual(kw["img_size"], (24, 40))
        self.assertEqual(kw["depth_mode"][0], "exp")
        self.assertEqual(kw["depth_mode"][1], -math.inf)
        self.assertEqual(kw["conf_mode"], ("exp", 1, math.inf))
        self.assertIs(kw["landscape_only"], False)

    def test_released_strings(self):
        kw = cut3r_config.parse_constructor(RELEASED_512_DPT)
        self.assertEqual(kw["freeze"], "encoder")
        self.assertNotIn("state_dec_num_heads", kw)  # the default (16) applies
        kw = cut3r_config.parse_constructor(RELEASED_224_LINEAR)
        self.assertNotIn("patch_size", kw)

    def test_ttt3r_keyword(self):
        kw = cut3r_config.parse_constructor("ARCroco3DStereo(ARCroco3DStereoConfig(model_update_type='ttt3r'))")
        self.assertEqual(kw, {"model_update_type": "ttt3r"})

    def test_rejects(self):
        bad = {
            "os.system('ls')": "expected ARCroco3DStereo",
            "ARCroco3DStereo(ARCroco3DStereoConfig(state_size=__import__('os')))": "a call",
            "ARCroco3DStereo(ARCroco3DStereoConfig(state_size=os.sep))": "Attribute",
            "ARCroco3DStereo(ARCroco3DStereoConfig(state_size=x))": "name 'x'",
            "ARCroco3DStereo(ARCroco3DStereoConfig(state_size=1, state_size=2))": "given twice",
            "ARCroco3DStereo(ARCroco3DStereoConfig(hidden=3))": "no keyword 'hidden'",
            "ARCroco3DStereo(ARCroco3DStereoConfig(**{'state_size': 3}))": "'**'",
            "ARCroco3DStereo(ARCroco3DStereoConfig(16))": "keyword arguments only",
            "ARCroco3DStereo(ARCroco3DStereoConfig(), 3)": "expected ARCroco3DStereo",
            "CroCoNet(CrocoConfig())": "model 'CroCoNet'",
            "ARCroco3DStereo(ARCroco3DStereoConfig(state_size=16)": "not an expression",
            "ARCroco3DStereo(ARCroco3DStereoConfig(state_size=-'a'))": "unary sign",
            "ARCroco3DStereo(ARCroco3DStereoConfig(state_size=1+1))": "BinOp",
            "": "no model string",
        }
        for text, phrase in bad.items():
            with self.assertRaises(ConfigError, msg=text) as cm:
                cut3r_config.parse_constructor(text)
            self.assertIn(phrase, str(cm.exception), text)


class ConfigFromShapes(unittest.TestCase):
    def build(self, which, replace=None, text=None):
        text = text or common.golden_constructor(GOLDEN[which][1])
        for a, b in (replace or {}).items():
            self.assertIn(a, text)
            text = text.replace(a, b)
        return cut3r_config.build_model_config(cut3r_config.parse_constructor(text), golden_shapes(which))

    def test_shape_generator_matches_golden(self):
        # The test's own shape generator reproduces both golden state dicts exactly (names, order, shapes).
        lin = cut3r_shapes.cut3r_shapes(32, 2, 16, 4, 16, 8, 8, "linear")
        self.assertEqual(lin, list(golden_shapes("linear").items()))
        dpt = cut3r_shapes.cut3r_shapes(32, 2, 16, 4, 16, 8, 16, "dpt", dpt=(8, 4, (4, 8, 12, 16)))
        self.assertEqual(dpt, list(golden_shapes("dpt").items()))

    def test_golden_configs(self):
        for which in ("linear", "dpt"):
            diffs = common.diff_json(self.build(which), golden_model(which))
            self.assertEqual([d for d in diffs if d[0] not in common.NOT_REPRODUCIBLE], [], which)

    def test_released_512_dpt(self):
        entries = cut3r_shapes.cut3r_shapes(1024, 24, 768, 12, 768, 256, 16, "dpt")
        self.assertEqual(cut3r_shapes.unique_parameters(entries), CUT3R_512_PARAMETERS)
        m = cut3r_config.build_model_config(cut3r_config.parse_constructor(RELEASED_512_DPT), dict(entries))
        expect = {"enc_embed_dim": 1024, "enc_depth": 24, "enc_num_heads": 16, "enc_head_dim": 64,
                  "dec_embed_dim": 768, "dec_depth": 12, "dec_num_heads": 12, "dec_head_dim": 64,
                  "state_dec_num_heads": 16, "state_head_dim": 48, "state_size": 768, "state_pos_grid_width": 28,
                  "local_mem_size": 256, "patch_size": 16, "img_size_ctor": [512, 512], "landscape_only": False,
                  "patch_embed_cls": "ManyAR_PatchEmbed", "head_type": "dpt", "n_layernorms": 24 * 2 + 1 + 5 +
                  2 * (12 * 4 + 1) + 16 + 4}
        for k, v in expect.items():
            self.assertEqual(m[k], v, k)
        self.assertEqual(m["pose_retriever"]["mem_shape"], [256, 1536])
        self.assertEqual(m["pose_retriever"]["head_dim"], 128)
        d = m["dpt_head"]
        self.assertEqual((d["feature_dim"], d["last_dim"], d["layer_dims"]), (256, 128, [96, 192, 384, 768]))
        self.assertEqual(d["hooks"], [0, 6, 9, 12])
        self.assertEqual(d["dim_tokens"], [1024, 768, 768, 768])
        self.assertEqual(d["num_channels"], {"dpt_self": 4, "dpt_cross": 4, "dpt_rgb": 3})
        self.assertIn("as hard-coded", d["note"])
        self.assertEqual(m["pose_head_mlp"], {"in": 768, "hidden": 3072, "out": 7, "act": "GELU"})

    def test_released_224_linear_defaults(self):
        entries = cut3r_shapes.cut3r_shapes(1024, 24, 768, 12, 768, 256, 16, "linear")
        m = cut3r_config.build_model_config(cut3r_config.parse_constructor(RELEASED_224_LINEAR), dict(entries))
        self.assertEqual(m["patch_size"], 16)                   # CrocoConfig default
        self.assertEqual(m["patch_embed_cls"], "PatchEmbedDust3R")  # ARCroco3DStereoConfig default
        self.assertIs(m["landscape_only"], True)                 # default: portrait images are transposed
        self.assertEqual(m["state_dec_num_heads"], 16)
        self.assertEqual(m["local_mem_size"], 256)
        self.assertEqual(m["img_size_ctor"], [224, 224])
        self.assertEqual(m["linear_head"], {"mlp_hidden": 3072, "proj_out": 1024, "rgb_out": 768,
                                            "cross_proj_out": 1024})

    def test_defaults_are_cross_checked_too(self):
        # A string that omits state_size takes it from the tensors (the default 324 is not forced on them) ...
        text = common.golden_constructor(GOLDEN["linear"][1]).replace("state_size=16, ", "")
        m = self.build("linear", text=text)
        self.assertEqual(m["state_size"], 16)
        # ... but a default that shapes cannot show (heads) applies: 16 heads do not divide dec width 16 into
        # RoPE-compatible head dims.
        text = common.golden_constructor(GOLDEN["linear"][1]).replace(", state_dec_num_heads=2", "")
        with self.assertRaises(ConfigError) as cm:
            self.build("linear", text=text)
        self.assertIn("state_dec_num_heads=16", str(cm.exception))

    def test_mismatches_name_the_keyword_and_tensor(self):
        cases = {
            "patch_size=8": ("patch_size=16", "patch_embed.proj.weight"),
            "state_size=16": ("state_size=32", "register_tokens.weight"),
            "local_mem_size=8": ("local_mem_size=4", "pose_retriever.mem"),
            "dec_depth=4": ("dec_depth=3", "dec_blocks"),
            "enc_depth=2": ("enc_depth=3", "enc_blocks"),
            "ray_enc_depth=2": ("ray_enc_depth=1", "enc_blocks_ray_map"),
            "dec_embed_dim=16": ("dec_embed_dim=24", "decoder_embed.weight"),
            "rgb_head=True": ("rgb_head=False", "RGB head"),
            "img_size=(24, 40)": ("img_size=(24, 44)", "multiple of patch_size"),
            "enc_num_heads=2": ("enc_num_heads=16", "multiple of 4"),
            "dec_num_heads=2": ("dec_num_heads=3", "does not divide"),
        }
        for old, (new, phrase) in cases.items():
            with self.assertRaises(ConfigError, msg=new) as cm:
                self.build("linear", {old: new})
            msg = str(cm.exception)
            self.assertIn(phrase, msg, new)
            self.assertIn(new.split("=")[0], msg, new)

    def test_unsupported_variants(self):
        for old, new, phrase in (("pos_embed='RoPE100'", "pos_embed='cosine'", "not supported"),
                                 ("output_mode='pts3d+pose'", "output_mode='pts3d'", "not supported"),
                                 ("pose_head=True", "pose_head=False", "pose token"),
                                 ("head_type='linear'", "head_type='dpt'", "linear head"),
                                 ("patch_embed_cls='ManyAR_PatchEmbed'", "patch_embed_cls='Foo'", "unknown")):
            with self.assertRaises(ConfigError) as cm:
                self.build("linear", {old: new})
            self.assertIn(phrase, str(cm.exception), new)
        with self.assertRaises(ConfigError) as cm:
            self.build("dpt", {"patch_size=16": "patch_size=8"})
        self.assertIn("patch_size", str(cm.exception))

    def test_enc_dim_not_a_multiple_of_the_ray_heads_converts_with_a_warning(self):
        # enc_embed_dim = 24 (enc_num_heads = 2, head dim 12): PyTorch builds and saves this model; only its ray-map
        # encoder (16 heads) cannot run. The config is built, the warning says so.
        text = common.golden_constructor(GOLDEN["linear"][1]).replace("enc_embed_dim=32", "enc_embed_dim=24")
        shapes = dict(cut3r_shapes.cut3r_shapes(24, 2, 16, 4, 16, 8, 8, "linear"))
        said = []
        m = cut3r_config.build_model_config(cut3r_config.parse_constructor(text), shapes, warn=said.append)
        self.assertEqual(m["enc_embed_dim"], 24)
        self.assertEqual(len(said), 1)
        self.assertIn("enc_embed_dim 24 is not a multiple of the ray-map encoder's 16 heads", said[0])
        self.assertIn("cannot run", said[0])
        said.clear()
        cut3r_config.build_model_config(cut3r_config.parse_constructor(common.golden_constructor(GOLDEN["linear"][1])),
                                        golden_shapes("linear"), warn=said.append)
        self.assertEqual(said, [])  # enc_embed_dim = 32: nothing to say

    def test_dpt_widths_come_from_shapes(self):
        m = self.build("dpt")
        self.assertEqual(m["dpt_head"]["layer_dims"], [4, 8, 12, 16])
        shapes = golden_shapes("dpt")
        shapes["downstream_head.dpt_rgb.scratch.layer_rn.0.weight"] = (9, 4, 3, 3)
        with self.assertRaises(ConfigError) as cm:
            cut3r_config.build_model_config(
                cut3r_config.parse_constructor(common.golden_constructor(GOLDEN["dpt"][1])), shapes)
        self.assertIn("dpt_rgb", str(cm.exception))


class FloatConversion(unittest.TestCase):
    F16 = [(1.0, 0x3C00), (-2.5, 0xC100), (0.1, 0x2E66), (65504.0, 0x7BFF), (65519.0, 0x7BFF),
           (65520.0, 0x7C00), (-1e6, 0xFC00), (1e-8, 0x0000), (2.0 ** -24, 0x0001), (1.5 * 2.0 ** -24, 0x0002),
           (1 + 2.0 ** -11, 0x3C00), (1 + 3 * 2.0 ** -11, 0x3C02), (math.inf, 0x7C00), (-math.inf, 0xFC00),
           (-0.0, 0x8000)]
    BF16 = [(0x3F800000, 0x3F80), (0x3F808000, 0x3F80), (0x3F818000, 0x3F82), (0x3F808001, 0x3F81),
            (0x3DCCCCCD, 0x3DCD), (0x7F7FFFFF, 0x7F80), (0x7F800000, 0x7F80), (0xFF800000, 0xFF80),
            (0x7FC00000, 0x7FC0), (0x7F800001, 0x7FC0), (0xFFFFFFFF, 0x7FC0), (0x80000000, 0x8000),
            (0x00000001, 0x0000), (0x00008000, 0x0000), (0x00018000, 0x0002)]

    def test_f16_round_to_nearest_even(self):
        for value, bits in self.F16:
            data = struct.pack("<f", value)
            got = struct.unpack("<H", safetensors_out.convert(data, "F32", "F16"))[0]
            self.assertEqual(got, bits, f"{value!r}: {got:04x} != {bits:04x}")
        nan = struct.unpack("<H", safetensors_out.convert(struct.pack("<f", math.nan), "F32", "F16"))[0]
        self.assertEqual(nan & 0x7C00, 0x7C00)
        self.assertNotEqual(nan & 0x03FF, 0)

    def test_f16_round_trip(self):
        values = [1.0, -2.5, 0.1, 65504.0, 2.0 ** -24, 3.140625, -0.000123]
        data = struct.pack(f"<{len(values)}f", *values)
        back = struct.unpack(f"<{len(values)}f", safetensors_out.convert(
            safetensors_out.convert(data, "F32", "F16"), "F16", "F32"))
        for v, b in zip(values, back):
            self.assertLessEqual(abs(v - b), abs(v) * 2.0 ** -11 + 2.0 ** -25, v)
        self.assertEqual(back[:5], (1.0, -2.5, 0.0999755859375, 65504.0, 2.0 ** -24))
        self.assertEqual(back[5], 3.140625)  # exactly representable

    def test_bf16_round_to_nearest_even(self):
        for u, bits in self.BF16:
            data = struct.pack("<I", u)
            got = struct.unpack("<H", safetensors_out.convert(data, "F32", "BF16"))[0]
            self.assertEqual(got, bits, f"{u:08x}: {got:04x} != {bits:04x}")
            self.assertEqual(safetensors_out.bf16_bits_from_f32_bits(u), bits)

    def test_bf16_fast_path_equals_reference(self):
        weights = b"".join(t[3] for t in common.read_tensors(os.path.join(GOLDEN["dpt"][1], "weights.safetensors")))
        noise = os.urandom(1 << 16)  # random bit patterns: NaNs and Infs take the per-element path
        for data in (weights, noise, weights[:4 * 1000]):
            n = len(data) // 4
            words = struct.unpack(f"<{n}I", data[: 4 * n])
            want = struct.pack(f"<{n}H", *[safetensors_out.bf16_bits_from_f32_bits(u) for u in words])
            self.assertEqual(safetensors_out.f32_to_bf16(data[: 4 * n]), want)
        back = safetensors_out.convert(struct.pack("<H", 0x3F82), "BF16", "F32")
        self.assertEqual(struct.unpack("<f", back)[0], 1.015625)

    def test_f16_fast_path_equals_struct(self):
        # every exponent with boundary mantissas, both signs, plus random bit patterns and small weights
        words = [s | (e << 23) | m for s in (0, 0x80000000) for e in range(256)
                 for m in (0, 1, 0x1000, 0x1FFF, 0x2000, 0x3000, 0x7FEFFF, 0x7FF000, 0x7FFFFF)]
        data = struct.pack(f"<{len(words)}I", *words) + os.urandom(1 << 16)
        data += struct.pack("<4f", 3e-5, 6.1e-5, 1.2e-4, -6.0e-8)
        n = len(data) // 4
        got = safetensors_out.convert(data, "F32", "F16")
        for i, v in enumerate(struct.unpack(f"<{n}f", data)):
            g = got[2 * i: 2 * i + 2]
            if math.isnan(v):
                bits = struct.unpack("<H", g)[0]
                self.assertTrue(bits & 0x7C00 == 0x7C00 and bits & 0x3FF, f"NaN -> {bits:04x}")
                continue
            try:
                want = struct.pack("<e", v)
            except OverflowError:
                want = struct.pack("<e", math.copysign(math.inf, v))
            self.assertEqual(g, want, f"{v!r} ({struct.unpack_from('<I', data, 4 * i)[0]:08x})")

    def test_f64_and_saturation(self):
        data = struct.pack("<3d", 1.0 / 3.0, 1e300, -1e300)
        self.assertEqual(struct.unpack("<3f", safetensors_out.convert(data, "F64", "F32")),
                         (struct.unpack("<f", struct.pack("<f", 1.0 / 3.0))[0], math.inf, -math.inf))
        self.assertEqual(safetensors_out.convert(data, "F64", "F64"), data)

    def test_cli_dtype_f16_and_bf16(self):
        golden = common.read_tensors(os.path.join(GOLDEN["linear"][1], "weights.safetensors"))
        for flag, dtype, size in (("f16", "F16", 2), ("bf16", "BF16", 2)):
            with tempfile.TemporaryDirectory() as tmp:
                out = os.path.join(tmp, "m")
                r = common.run_converter(GOLDEN["linear"][0], "--out", out, "--dtype", flag, "--quiet")
                self.assertEqual(r.returncode, 0, r.stderr)
                got = common.read_tensors(os.path.join(out, "weights.safetensors"))
                self.assertEqual([g[0] for g in got], [g[0] for g in golden])
                for (name, dt, shape, data), (_, _, gshape, gdata) in zip(got, golden):
                    self.assertEqual((dt, shape), (dtype, gshape), name)
                    n = len(gdata) // 4
                    vals = struct.unpack(f"<{n}f", gdata)
                    if dtype == "F16":
                        want = b"".join(struct.pack("<e", v) for v in vals)  # per element: independent of batching
                    else:
                        want = struct.pack(f"<{n}H", *[safetensors_out.bf16_bits_from_f32_bits(u)
                                                       for u in struct.unpack(f"<{n}I", gdata)])
                    self.assertEqual(data, want, name)
                    self.assertEqual(len(data), n * size)
                with open(os.path.join(out, "config.json")) as f:
                    cfg = json.load(f)
                self.assertEqual(cfg["weights"]["dtype"], dtype)


class StridedReads(unittest.TestCase):
    """tensor_chunks gathers any strided view in row-major order, against per-element index arithmetic."""

    LAYOUTS = [
        ((3, 4), (1, 3), 0),            # transposed
        ((2, 3, 4), (12, 1, 3), 5),     # inner dims transposed, offset
        ((2, 3, 4), (1, 8, 2), 1),      # fully permuted
        ((4, 5), (10, 2), 2),           # every other element
        ((3, 1, 4), (4, 99, 1), 0),     # size-1 dim with any stride: contiguous
        ((2, 6), (6, 1), 7),            # contiguous at an offset
        ((3, 4), (0, 1), 3),            # broadcast rows
        ((3, 4), (4, 0), 0),            # broadcast columns
        ((0, 4), (4, 1), 0),            # empty
        ((2, 2, 2, 2), (1, 2, 4, 8), 0),  # reversed strides, 4-D
    ]

    def test_layouts(self):
        import collections
        import convert_checkpoint
        import torch_writer as tw
        values = list(range(1000, 1100))
        for fmt, dtype, item in (("f", "F32", 4), ("q", "I64", 8), ("e", "F16", 2)):
            storage = tw.Storage("0", dtype, struct.pack(f"<{len(values)}{fmt}", *values))
            model = collections.OrderedDict()
            for i, (shape, stride, offset) in enumerate(self.LAYOUTS):
                model[f"t{i}"] = tw.Tensor(storage, offset, shape, stride)
            for legacy in (False, True):
                with tempfile.TemporaryDirectory() as tmp:
                    p = os.path.join(tmp, "s.pth")
                    (tw.write_legacy if legacy else tw.write_zip)(p, {"model": model})
                    with torch_checkpoint.open_checkpoint(p) as ckpt:
                        state = torch_checkpoint.state_dict_of(ckpt)
                        for i, (shape, stride, offset) in enumerate(self.LAYOUTS):
                            want = []
                            idx = [0] * len(shape)
                            total = 1
                            for d in shape:
                                total *= d
                            for _ in range(total):
                                want.append(values[offset + sum(a * b for a, b in zip(idx, stride))])
                                for d in reversed(range(len(shape))):
                                    idx[d] += 1
                                    if idx[d] < shape[d]:
                                        break
                                    idx[d] = 0
                            for chunk in (8, 1 << 20):
                                got = b"".join(convert_checkpoint.tensor_chunks(ckpt.source, state[f"t{i}"], chunk))
                                self.assertEqual(got, struct.pack(f"<{total}{fmt}", *want),
                                                 f"{dtype} {shape} {stride} +{offset} legacy={legacy}")


class Unpickler(unittest.TestCase):
    def test_omegaconf_args_become_plain(self):
        with torch_checkpoint.open_checkpoint(GOLDEN["linear"][0]) as ckpt:
            args = torch_checkpoint.plain_config(ckpt.obj["args"])
            self.assertEqual(args["seed"], 0)
            self.assertEqual(args["num_views"], 8)
            self.assertEqual(args["lr"], 1e-06)
            self.assertIsInstance(args["resolution"], list)
            self.assertEqual(args["model"], common.golden_constructor(GOLDEN["linear"][1]))
            self.assertEqual(ckpt.obj["epoch"], 7)
            self.assertEqual(ckpt.obj["scaler"]["growth_interval"], 2000)
            step = ckpt.obj["optimizer"]["state"][0]["step"]
            self.assertIsInstance(step, torch_checkpoint.TensorRef)
            self.assertEqual(step.shape, ())
            self.assertEqual(ckpt.info["archive_folder"], "checkpoint")

    def test_globals_outside_the_list_are_refused(self):
        import io
        for module, name in (("os", "system"), ("builtins", "exec"), ("builtins", "__import__"),
                             ("collections", "namedtuple"), ("torch", "load"), ("numpy", "load"),
                             ("torch._utils", "_rebuild_device_tensor_from_numpy"), ("copyreg", "_reconstructor"),
                             ("omegaconf", "OmegaConf")):
            data = b"\x80\x02c" + module.encode() + b"\n" + name.encode() + b"\n."
            with self.assertRaises(torch_checkpoint.CheckpointError) as cm:
                torch_checkpoint._unpickle(io.BytesIO(data), "test")
            self.assertIn(f"'{module}.{name}'", str(cm.exception))

    def test_defaultdict_factory_is_never_called(self):
        import io
        # defaultdict(dict) as omegaconf pickles it: becomes a plain dict, whatever the factory is
        data = b"\x80\x02ccollections\ndefaultdict\nc__builtin__\ndict\n\x85R."
        self.assertEqual(torch_checkpoint._unpickle(io.BytesIO(data), "test"), {})


if __name__ == "__main__":
    unittest.main()
