"""Bad input: every case must end with exit status 1, a one-line message naming the fault, nothing executed, and no
output file left behind (neither final nor temporary)."""

import collections
import os
import shutil
import struct
import tempfile
import unittest
import zipfile

import common
import torch_writer as tw
from common import GOLDEN


class BadInput(unittest.TestCase):
    def setUp(self):
        self._tmp = tempfile.TemporaryDirectory()
        self.tmp = self._tmp.name
        self.marker = os.path.join(self.tmp, "MARKER")

    def tearDown(self):
        self._tmp.cleanup()

    def path(self, name):
        return os.path.join(self.tmp, name)

    # Most cases call the CLI's main() in-process (fast); the ones in SUBPROCESS run the script as a user would.
    SUBPROCESS = {"test_not_a_zip", "test_forbidden_global_opcode", "test_truncated_storage",
                  "test_corrupt_storage_leaves_no_partial_file", "test_missing_model_key"}

    def expect_failure(self, ckpt, *phrases, extra=(), precreate=False):
        out = self.path("out")
        if precreate:
            os.makedirs(out, exist_ok=True)
        run = common.run_converter if self._testMethodName in self.SUBPROCESS else common.run_converter_in_process
        r = run(ckpt, "--out", out, *extra)
        self.assertEqual(r.returncode, 1, f"stdout={r.stdout!r} stderr={r.stderr!r}")
        lines = r.stderr.strip().splitlines()
        self.assertEqual(len(lines), 1, f"one-line message expected, got {r.stderr!r}")
        self.assertTrue(lines[0].startswith("convert_checkpoint: error: "), lines[0])
        for p in phrases:
            self.assertIn(p, lines[0])
        self.assertNotIn("Traceback", r.stderr)
        if precreate:
            self.assertEqual(os.listdir(out), [], "partial output left behind")
        else:
            self.assertFalse(os.path.exists(out), "output folder left behind")
        self.assertFalse(os.path.exists(self.marker), "the checkpoint executed code")
        return lines[0]

    def golden_obj(self, which="linear", args_model=None):
        """The golden checkpoint's content, rebuilt with the test writer (one storage per tensor)."""
        tensors = common.read_tensors(os.path.join(GOLDEN[which][1], "weights.safetensors"))
        model = collections.OrderedDict()
        for i, (name, dtype, shape, data) in enumerate(tensors):
            model[name] = tw.Tensor(tw.Storage(str(i), dtype, data), 0, shape)
        text = common.golden_constructor(GOLDEN[which][1]) if args_model is None else args_model
        return {"model": model, "args": {"model": text}}

    # -- not a checkpoint --
    def test_not_a_zip(self):
        p = self.path("text.pth")
        with open(p, "w") as f:
            f.write("hello, this is not a checkpoint\n")
        self.expect_failure(p, "not a PyTorch checkpoint", "zip archive")

    def test_empty_file(self):
        p = self.path("empty.pth")
        open(p, "wb").close()
        self.expect_failure(p, "is empty")

    def test_missing_file(self):
        self.expect_failure(self.path("nope.pth"), "cannot read")

    def test_zip_without_pickle(self):
        p = self.path("nopickle.pth")
        with zipfile.ZipFile(p, "w") as z:
            z.writestr("archive/version", "3\n")
            z.writestr("archive/data/0", b"\0" * 16)
        self.expect_failure(p, "without a data.pkl")

    def test_truncated_archive(self):
        src = GOLDEN["linear"][0]
        p = self.path("half.pth")
        with open(src, "rb") as f:
            data = f.read()
        with open(p, "wb") as f:
            f.write(data[: len(data) // 2])
        self.expect_failure(p, "not a readable zip archive")

    # -- forbidden globals: nothing may run --
    def forbidden_zip(self, pickle_bytes, name="evil.pth"):
        p = self.path(name)
        with zipfile.ZipFile(p, "w") as z:
            z.writestr("archive/data.pkl", pickle_bytes)
            z.writestr("archive/version", "3\n")
        return p

    def _cmd(self):
        cmd = f"touch {self.marker}".encode()
        return b"X" + struct.pack("<I", len(cmd)) + cmd

    def test_forbidden_global_opcode(self):
        # protocol 2: GLOBAL 'os system', the command, TUPLE1, REDUCE, STOP
        evil = b"\x80\x02cos\nsystem\n" + self._cmd() + b"\x85R."
        self.expect_failure(self.forbidden_zip(evil), "'os.system'", "refusing")

    def test_forbidden_stack_global(self):
        # protocol 4: SHORT_BINUNICODE 'builtins', 'eval', STACK_GLOBAL, ...
        expr = f"__import__('os').system('touch {self.marker}')".encode()
        evil = (b"\x80\x04\x8c\x08builtins\x8c\x04eval\x93" + b"X" + struct.pack("<I", len(expr)) + expr
                + b"\x85R.")
        self.expect_failure(self.forbidden_zip(evil), "'builtins.eval'")

    def test_forbidden_global_nested_in_model(self):
        # a forbidden global deep inside an otherwise valid dict: refused at the global, before any call
        evil = (b"\x80\x02}q\x00X\x05\x00\x00\x00modelq\x01}q\x02X\x01\x00\x00\x00wcsubprocess\ncall\n"
                + b"]q\x03(X\x05\x00\x00\x00touchX" + struct.pack("<I", len(self.marker)) + self.marker.encode()
                + b"e\x85Rss.")
        self.expect_failure(self.forbidden_zip(evil), "'subprocess.call'")

    def test_forbidden_global_in_legacy_file(self):
        p = self.path("evil_legacy.pth")
        with open(p, "wb") as f:
            f.write(b"\x80\x02cposix\nsystem\n" + self._cmd() + b"\x85R.")
        self.expect_failure(p, "'posix.system'")

    def test_allow_global_reads_it_as_inert_data(self):
        # args holding an object of an unknown class: refused by default, read as inert data with --allow-global,
        # and its constructor is never called (here it would have run os.system)
        obj = self.golden_obj()
        data, _ = tw.dumps(obj)
        self.assertTrue(data.endswith(b"u."))
        cmd = f"touch {self.marker}".encode()
        decoration = (b"X\x05\x00\x00\x00extracos\nsystem\nX" + struct.pack("<I", len(cmd)) + cmd + b"\x85R")
        evil = data[:-2] + decoration + b"u."
        p = self.forbidden_zip(evil, "decorated.pth")
        with zipfile.ZipFile(p, "a") as z:  # the storages of the rebuilt golden object
            for i, (_, _, _, raw) in enumerate(common.read_tensors(os.path.join(GOLDEN["linear"][1],
                                                                                "weights.safetensors"))):
                z.writestr(f"archive/data/{i}", raw)
        line = self.expect_failure(p, "'os.system'", "--allow-global os.system")
        self.assertIn("refusing", line)
        out = self.path("ok")
        r = common.run_converter(p, "--out", out, "--allow-global", "os.system", "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertFalse(os.path.exists(self.marker), "an allowed global was called")
        self.assertEqual(sorted(os.listdir(out)), ["config.json", "weights.safetensors"])

    def test_getattr_is_refused(self):
        evil = b"\x80\x02c__builtin__\ngetattr\n."
        self.expect_failure(self.forbidden_zip(evil), "'builtins.getattr'")

    # -- damaged storages --
    def rewrite_member(self, src, dst, member_suffix, change):
        with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
            done = False
            for info in zin.infolist():
                data = zin.read(info.filename)
                if not done and info.filename.endswith(member_suffix):
                    data = change(data)
                    done = True
                zout.writestr(info.filename, data)
        self.assertTrue(done)

    def test_truncated_storage(self):
        p = self.path("truncated_storage.pth")
        self.rewrite_member(GOLDEN["linear"][0], p, "/data/3", lambda d: d[:-4])
        self.expect_failure(p, "truncated", "data/3")

    def test_truncated_legacy_file(self):
        src = GOLDEN["linear_legacy"][0]
        p = self.path("truncated_legacy.pth")
        with open(src, "rb") as f:
            data = f.read()
        with open(p, "wb") as f:
            f.write(data[:-1000])
        self.expect_failure(p, "truncated")

    def test_corrupt_storage_leaves_no_partial_file(self):
        # A flipped byte in a storage (same size): found by the CRC-32 check while writing, after other tensors were
        # already written to the temporary file; the existing output folder must be left empty.
        src = GOLDEN["dpt"][0]
        p = self.path("corrupt.pth")
        with open(src, "rb") as f:
            data = bytearray(f.read())
        with zipfile.ZipFile(src) as z:
            names = z.namelist()
            last = sorted((z.getinfo(n) for n in names if "/data/" in n), key=lambda i: i.header_offset)[-5]
            with open(src, "rb") as f:
                f.seek(last.header_offset + 26)
                n, m = struct.unpack("<HH", f.read(4))
            pos = last.header_offset + 30 + n + m + 1
        data[pos] ^= 0x40
        with open(p, "wb") as f:
            f.write(bytes(data))
        self.expect_failure(p, "corrupt", "CRC-32", precreate=True)

    def test_corrupt_deflated_storage(self):
        obj = self.golden_obj()
        p = self.path("deflated.pth")
        tw.write_zip(p, obj, compression=zipfile.ZIP_DEFLATED)
        with zipfile.ZipFile(p) as z:
            info = max((z.getinfo(n) for n in z.namelist() if "/data/" in n), key=lambda i: i.compress_size)
        with open(p, "rb") as f:
            data = bytearray(f.read())
        data[info.header_offset + 30 + len(info.filename) + info.compress_size // 2] ^= 0xFF
        with open(p, "wb") as f:
            f.write(bytes(data))
        self.expect_failure(p, info.filename, precreate=True)

    # -- checkpoint content --
    def test_missing_model_key(self):
        obj = self.golden_obj()
        obj["state_dict"] = obj.pop("model")
        p = self.path("nomodel.pth")
        tw.write_zip(p, obj)
        self.expect_failure(p, "no 'model' entry", "'state_dict'")

    def test_model_not_a_state_dict(self):
        p = self.path("modellist.pth")
        tw.write_zip(p, {"model": [1, 2, 3]})
        self.expect_failure(p, "expected a state dict")

    def test_unknown_model_string(self):
        p = self.path("unknown.pth")
        tw.write_zip(p, self.golden_obj(args_model="DUSt3R(DUSt3RConfig(enc_embed_dim=32))"))
        self.expect_failure(p, "unknown model string", "DUSt3R")

    def test_no_model_string(self):
        obj = self.golden_obj()
        del obj["args"]
        p = self.path("noargs.pth")
        tw.write_zip(p, obj)
        self.expect_failure(p, "no args.model")
        # ... which --model-string then supplies
        out = self.path("ok")
        r = common.run_converter(p, "--out", out, "--model-string", common.golden_constructor(GOLDEN["linear"][1]),
                                 "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertEqual(sorted(os.listdir(out)), ["config.json", "weights.safetensors"])
        shutil.rmtree(out)

    def test_model_string_with_code(self):
        text = f"ARCroco3DStereo(ARCroco3DStereoConfig(state_size=__import__('os').system('touch {self.marker}')))"
        self.expect_failure(GOLDEN["linear"][0], "unknown model string", "a call", extra=("--model-string", text))

    def test_model_string_contradicts_shapes(self):
        text = common.golden_constructor(GOLDEN["linear"][1]).replace("enc_embed_dim=32", "enc_embed_dim=64")
        p = self.path("mismatch.pth")
        tw.write_zip(p, self.golden_obj(args_model=text))
        self.expect_failure(p, "enc_embed_dim=64", "patch_embed.proj.weight", "[32, 3, 8, 8]")

    def test_head_type_contradicts_tensors(self):
        text = common.golden_constructor(GOLDEN["dpt"][1]).replace("head_type='dpt'", "head_type='linear'")
        self.expect_failure(GOLDEN["dpt"][0], "head_type='linear'", "dpt head", extra=("--model-string", text))

    def test_unexpected_tensor(self):
        obj = self.golden_obj()
        obj["model"]["extra_module.weight"] = tw.Tensor(tw.Storage("x", "F32", b"\0" * 8), 0, (2,))
        p = self.path("extra.pth")
        tw.write_zip(p, obj)
        self.expect_failure(p, "extra_module.weight", "not part of")

    def test_missing_tensor(self):
        obj = self.golden_obj()
        del obj["model"]["dec_norm.weight"]
        p = self.path("missing.pth")
        tw.write_zip(p, obj)
        self.expect_failure(p, "dec_norm.weight", "missing")

    def test_tensor_outside_its_storage(self):
        obj = self.golden_obj()
        name = "enc_norm.weight"
        t = obj["model"][name]
        obj["model"][name] = tw.Tensor(t.storage, 2, t.shape)  # 2 elements past the end
        p = self.path("outside.pth")
        tw.write_zip(p, obj)
        self.expect_failure(p, "reaches element", "has only")

    def test_existing_output_needs_force(self):
        out = self.path("model")
        r = common.run_converter(GOLDEN["linear"][0], "--out", out, "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        before = os.path.getmtime(os.path.join(out, "config.json"))
        r = common.run_converter(GOLDEN["linear"][0], "--out", out)
        self.assertEqual(r.returncode, 1)
        self.assertIn("--force", r.stderr)
        self.assertEqual(os.path.getmtime(os.path.join(out, "config.json")), before)
        r = common.run_converter(GOLDEN["linear"][0], "--out", out, "--force", "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertEqual(sorted(os.listdir(out)), ["config.json", "weights.safetensors"])

    def test_failed_force_keeps_the_previous_output(self):
        out = self.path("model")
        r = common.run_converter(GOLDEN["linear"][0], "--out", out, "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        before = {n: open(os.path.join(out, n), "rb").read() for n in os.listdir(out)}
        bad = self.path("truncated_storage.pth")
        self.rewrite_member(GOLDEN["linear"][0], bad, "/data/7", lambda d: d[:-8])
        r = common.run_converter(bad, "--out", out, "--force")
        self.assertEqual(r.returncode, 1)
        self.assertIn("truncated", r.stderr)
        after = {n: open(os.path.join(out, n), "rb").read() for n in os.listdir(out)}
        self.assertEqual(after, before)

    def test_usage_error_exit_2(self):
        r = common.run_converter(GOLDEN["linear"][0])
        self.assertEqual(r.returncode, 2)
        r = common.run_converter(GOLDEN["linear"][0], "--out", self.path("x"), "--dtype", "f8")
        self.assertEqual(r.returncode, 2)
        self.assertFalse(os.path.exists(self.path("x")))


if __name__ == "__main__":
    unittest.main()
