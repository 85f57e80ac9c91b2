#!/usr/bin/env python3
"""Converts a CUT3R/TTT3R PyTorch checkpoint (.pth) into the afg model folder: DIR/config.json + DIR/weights.safetensors.

    python3 tools/convert_checkpoint.py cut3r_512_dpt_4_64.pth --out models/cut3r-512 [--dtype f32|f16|bf16]

Contract: weights.safetensors holds the checkpoint's `model` state dict ('module.' prefix stripped) with the same
names, order, shapes and bytes (dtype kept unless --dtype converts the floating tensors, rounding to nearest even);
entries that share storage in the checkpoint are each written in full. config.json's "model" section is built from
the checkpoint's constructor string (args.model) and cross-checked against the tensor shapes (tools/cut3r_config.py).
The checkpoint is read with a restricted unpickler and storage by storage (tools/torch_checkpoint.py); memory use is
bounded by --chunk-mib, not by the checkpoint size. Output is atomic: temporary files renamed at the end, removed on
any error. Exit status: 0 success, 1 a bad or unsupported checkpoint (one-line message on stderr), 2 usage.
Standard library only.
"""

import argparse
import json
import os
import shutil
import sys
import tempfile
import zlib

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import cut3r_config  # noqa: E402
import safetensors_out  # noqa: E402
import torch_checkpoint  # noqa: E402
from cut3r_config import ConfigError  # noqa: E402
from torch_checkpoint import CheckpointError  # noqa: E402

DTYPE_NAMES = {"f32": "F32", "f16": "F16", "bf16": "BF16"}


class ConvertError(Exception):
    pass


def tensor_chunks(source, t, chunk_bytes, check_crc=True):
    """Yields the bytes of tensor t in row-major order, at most about chunk_bytes at a time."""
    key = t.storage.key
    item = t.itemsize
    base_elem = t.storage.elem_offset
    if t.numel == 0:
        return
    if t.is_contiguous():
        start = (base_elem + t.offset) * item
        total = t.nbytes
        whole = check_crc and start == 0 and total == source.size(key) and key not in source.verified
        if check_crc and not whole:
            source.verify(key)
        crc = 0
        pos = 0
        step = max(item, chunk_bytes - chunk_bytes % 8)
        while pos < total:
            n = min(step, total - pos)
            data = source.read(key, start + pos, n)
            if whole:
                crc = zlib.crc32(data, crc)
            yield data
            pos += n
        if whole:
            source.check_crc(key, crc)
        return
    if check_crc:
        source.verify(key)
    # Strided: drop size-1 dims, merge the trailing contiguous block, gather the last dim with a strided slice.
    dims = [(s, st) for s, st in zip(t.shape, t.stride) if s != 1]
    inner = 1
    while dims and dims[-1][1] == inner:
        inner *= dims[-1][0]
        dims.pop()
    if inner > 1:
        dims.append((1, 0))  # placeholder dim; the block of `inner` elements is read whole
    last_size, last_stride = dims[-1]
    outer = dims[:-1]
    fmt = {1: "B", 2: "H", 4: "I", 8: "Q"}[item]
    first, end = t.extent()
    span = (end - first) * item
    buf = None
    if span <= max(chunk_bytes, 1 << 26):
        buf = memoryview(source.read(key, (base_elem + first) * item, span)).cast(fmt)
    pending = []
    pending_bytes = 0
    index = [0] * len(outer)
    while True:
        off = t.offset - first + sum(i * st for i, (_, st) in zip(index, outer))
        if inner > 1:
            count, stride = inner, 1
        else:
            count, stride = last_size, last_stride
        if stride == 0:  # a broadcast (expanded) dimension: one element repeated
            piece = source.read(key, (base_elem + first + off) * item, item) * count
        elif buf is not None:
            piece = buf[off: off + (count - 1) * stride + 1: stride].tobytes()
        else:
            raw = memoryview(source.read(key, (base_elem + first + off) * item, ((count - 1) * stride + 1) * item))
            piece = raw.cast(fmt)[::stride].tobytes()
        pending.append(piece)
        pending_bytes += len(piece)
        if pending_bytes >= chunk_bytes:
            yield b"".join(pending)
            pending, pending_bytes = [], 0
        # next outer index (row-major)
        d = len(outer) - 1
        while d >= 0:
            index[d] += 1
            if index[d] < outer[d][0]:
                break
            index[d] = 0
            d -= 1
        if d < 0:
            break
    if pending:
        yield b"".join(pending)


def _human(n):
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024.0


def convert(checkpoint_path, out_dir, dtype=None, model_string=None, force=False, chunk_mib=4, log=print,
            allow_globals=()):
    """Converts one checkpoint; returns the summary dict. Raises CheckpointError/ConfigError/ConvertError/OSError."""
    if dtype is not None and dtype not in DTYPE_NAMES.values():
        raise ConvertError(f"--dtype {dtype!r}: expected one of f32, f16, bf16")
    chunk = max(1, int(chunk_mib)) << 20
    with torch_checkpoint.open_checkpoint(checkpoint_path, allow_globals) as ckpt:
        state = torch_checkpoint.state_dict_of(ckpt)
        text = model_string if model_string is not None else torch_checkpoint.model_string_of(ckpt)
        if text is None:
            raise ConfigError(f"{checkpoint_path}: no args.model constructor string in the checkpoint; pass "
                              "--model-string 'ARCroco3DStereo(ARCroco3DStereoConfig(...))'")
        kwargs = cut3r_config.parse_constructor(text)
        unknown = cut3r_config.unknown_tensors(state)
        if unknown:
            raise ConfigError(f"tensor '{unknown[0]}' is not part of CUT3R's ARCroco3DStereo "
                              f"({len(unknown)} such tensors)")
        shapes = {n: t.shape for n, t in state.items()}
        model = cut3r_config.build_model_config(
            kwargs, shapes, warn=lambda text: print(f"convert_checkpoint: warning: {text}", file=sys.stderr))

        # plan the output
        entries = []
        seen_views = {}
        seen_keys = set()
        unique_names = []
        shared = 0
        params_all = 0
        for name, t in state.items():
            if t.dtype not in safetensors_out.ITEMSIZE:
                raise ConvertError(f"tensor '{name}' has unsupported dtype {t.dtype}")
            out_dtype = dtype if dtype and t.dtype in safetensors_out.FLOAT_DTYPES else t.dtype
            entries.append((name, t, out_dtype))
            view = (t.storage.key, t.storage.elem_offset + t.offset, t.shape, t.stride, t.dtype)
            params_all += t.numel
            if t.storage.key in seen_keys:
                shared += 1
            seen_keys.add(t.storage.key)
            if view not in seen_views:
                seen_views[view] = name
                unique_names.append(name)
        header, offsets, data_bytes = safetensors_out.header_bytes(
            [(n, od, t.shape, t.numel * safetensors_out.ITEMSIZE[od]) for n, t, od in entries],
            {"format": "pt", "source": os.path.basename(checkpoint_path),
             "converter": "afg tools/convert_checkpoint.py"})
        file_bytes = len(header) + data_bytes
        unique_params = sum(state[n].numel for n in unique_names)
        out_dtypes = sorted({od for _, _, od in entries})

        # output folder and free space
        created = False
        if not os.path.isdir(out_dir):
            if os.path.exists(out_dir):
                raise ConvertError(f"--out {out_dir} exists and is not a folder")
            os.makedirs(out_dir)
            created = True
        finals = {k: os.path.join(out_dir, k) for k in ("weights.safetensors", "config.json")}
        if not force:
            for p in finals.values():
                if os.path.exists(p):
                    raise ConvertError(f"{p} exists; pass --force to overwrite it")
        free = shutil.disk_usage(out_dir).free
        if free < file_bytes + (1 << 20):
            raise ConvertError(f"not enough space in {out_dir}: the weights need {file_bytes} bytes, {free} are free")

        temps = []
        published = []
        backups = []
        try:
            fd, tmp_w = tempfile.mkstemp(dir=out_dir, prefix=".weights.safetensors.", suffix=".tmp")
            temps.append(tmp_w)
            with os.fdopen(fd, "wb") as f:
                f.write(header)
                for (name, t, out_dtype), (begin, end) in zip(entries, offsets):
                    written = 0
                    for data in tensor_chunks(ckpt.source, t, chunk):
                        if out_dtype != t.dtype:
                            data = safetensors_out.convert(data, t.dtype, out_dtype)
                        f.write(data)
                        written += len(data)
                    if written != end - begin:
                        raise ConvertError(f"tensor '{name}': wrote {written} bytes, expected {end - begin}")
                f.flush()
                os.fsync(f.fileno())
            if os.path.getsize(tmp_w) != file_bytes:
                raise ConvertError(f"{tmp_w}: size {os.path.getsize(tmp_w)} != planned {file_bytes}")

            stem = os.path.splitext(os.path.basename(checkpoint_path))[0]
            config = {
                "name": stem,
                "source": {
                    "checkpoint": os.path.basename(checkpoint_path),
                    "format": ckpt.info.get("format"),
                    "constructor": text,
                    "converter": "tools/convert_checkpoint.py",
                },
                "model": model,
                "weights": {
                    "dtype": out_dtypes[0] if len(out_dtypes) == 1 else out_dtypes,
                    "state_dict_entries": len(entries),
                    "shared_storage_entries": shared,
                    "unique_parameters": unique_params,
                    "parameter_groups": cut3r_config.parameter_groups(shapes, unique_names),
                },
                "files": {"weights.safetensors": file_bytes},
            }
            for key in ("epoch", "best_so_far"):
                v = ckpt.obj.get(key)
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    config["source"][key] = v
            if "model_update_type" in kwargs:
                config["source"]["model_update_type"] = kwargs["model_update_type"]
            fd, tmp_c = tempfile.mkstemp(dir=out_dir, prefix=".config.json.", suffix=".tmp")
            temps.append(tmp_c)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(config, f, indent=1, allow_nan=False)
                f.write("\n")
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp_w, 0o644)
            os.chmod(tmp_c, 0o644)
            # Publish the pair: existing files (--force) are moved aside first and put back if anything fails, so the
            # folder ends with both new files or with what it held before.
            for name, final in finals.items():
                if os.path.exists(final):
                    backup = os.path.join(out_dir, f".{name}.old-{os.getpid()}")
                    os.replace(final, backup)
                    backups.append((backup, final))
            for tmp, final in ((tmp_w, finals["weights.safetensors"]), (tmp_c, finals["config.json"])):
                os.replace(tmp, final)
                temps.remove(tmp)
                published.append(final)
            for backup, _ in backups:
                os.unlink(backup)
            backups.clear()
        except BaseException:
            for p in temps + published:
                try:
                    os.unlink(p)
                except OSError:
                    pass
            for backup, final in backups:
                try:
                    os.replace(backup, final)
                except OSError:
                    pass
            if created:
                try:
                    os.rmdir(out_dir)
                except OSError:
                    pass
            raise

    summary = {
        "checkpoint": checkpoint_path, "format": ckpt.info.get("format"), "out": out_dir,
        "tensors": len(entries), "shared": shared, "parameters": unique_params, "parameters_with_duplicates":
        params_all, "bytes": file_bytes, "dtypes": out_dtypes, "model": model,
        "groups": config["weights"]["parameter_groups"],
    }
    if log:
        m = model
        log(f"converted {checkpoint_path} ({summary['format']} checkpoint) -> {out_dir}")
        log(f"  tensors: {len(entries)} ({shared} share storage with an earlier entry and are written in full)")
        log(f"  parameters: {unique_params:,} unique ({params_all:,} counting the duplicates)")
        log(f"  weights.safetensors: {file_bytes:,} bytes ({_human(file_bytes)}), dtype {', '.join(out_dtypes)}")
        head = m["head_type"]
        if head == "dpt":
            d = m["dpt_head"]
            head += f" (feature {d['feature_dim']}, last {d['last_dim']}, layers {d['layer_dims']})"
        else:
            head += f" (hidden {m['linear_head']['mlp_hidden']}, out {m['linear_head']['proj_out']})"
        log(f"  model: encoder {m['enc_embed_dim']}/{m['enc_depth']}/{m['enc_num_heads']}, decoder "
            f"{m['dec_embed_dim']}/{m['dec_depth']}/{m['dec_num_heads']}, state {m['state_size']} tokens "
            f"({m['state_dec_num_heads']} heads), pose memory {m['local_mem_size']} x {2 * m['dec_embed_dim']}, "
            f"patch {m['patch_size']}, img_size {m['img_size_ctor']}, head {head}")
        log("  parameters per module: " + ", ".join(f"{k} {v:,}" for k, v in summary["groups"].items()))
    return summary


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="convert_checkpoint.py",
        description="Convert a CUT3R/TTT3R .pth checkpoint into DIR/config.json + DIR/weights.safetensors "
                    "(Python standard library only).",
        epilog="example: python3 tools/convert_checkpoint.py cut3r_512_dpt_4_64.pth --out models/cut3r-512")
    parser.add_argument("checkpoint", help="the .pth file (torch.save zip archive or legacy format)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    parser.add_argument("--dtype", choices=sorted(DTYPE_NAMES), help="convert floating tensors (default: keep)")
    parser.add_argument("--model-string", help="constructor string to use when the checkpoint has no args.model")
    parser.add_argument("--force", action="store_true", help="overwrite an existing config.json/weights.safetensors")
    parser.add_argument("--chunk-mib", type=int, default=4, help="read/convert buffer size in MiB (default 4)")
    parser.add_argument("--quiet", action="store_true", help="no summary")
    parser.add_argument("--allow-global", action="append", default=[], metavar="MODULE.NAME",
                        help="read this pickled global as inert data (never called); for config decorations the "
                             "restricted unpickler does not know")
    args = parser.parse_args(argv)
    try:
        convert(args.checkpoint, args.out, DTYPE_NAMES.get(args.dtype), args.model_string, args.force,
                args.chunk_mib, None if args.quiet else print, args.allow_global)
    except (CheckpointError, ConfigError, ConvertError) as e:
        print(f"convert_checkpoint: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"convert_checkpoint: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("convert_checkpoint: interrupted; no output written", file=sys.stderr)
        return 130
    except Exception as e:  # a fault not foreseen above: still one line, still no partial output
        print(f"convert_checkpoint: error: {args.checkpoint}: unexpected {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
