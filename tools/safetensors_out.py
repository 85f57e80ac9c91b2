"""Streaming safetensors writer and float conversions (standard library only).

File layout written (the safetensors format): u64 little-endian header length n, then n bytes of compact JSON
{"__metadata__": {str: str}, name: {"dtype", "shape", "data_offsets": [begin, end]}, ...} in the given tensor
order, padded with spaces to a multiple of 8, then the tensors' bytes back to back, little-endian, row-major.

Conversions (applied to floating tensors only, chunk by chunk, never on the whole tensor):
  F32 -> F16 and F32 -> BF16 round to nearest, ties to even; values beyond the target's range become +-inf;
  NaN stays NaN (BF16: 0x7FC0, as torch). F16/BF16 -> F32 are exact. F64 -> F32/F16 round once to nearest-even;
  F64 -> BF16 goes through F32 (two roundings).
"""

import json
import math
import re
import struct

ITEMSIZE = {"F64": 8, "F32": 4, "F16": 2, "BF16": 2, "I64": 8, "I32": 4, "I16": 2, "I8": 1, "U8": 1, "BOOL": 1}
FLOAT_DTYPES = ("F64", "F32", "F16", "BF16")

_STRUCT_CODE = {"F64": "d", "F32": "f", "F16": "e"}

_lane_cache = {}


def _lanes(n, value):
    """An integer holding `value` in each of n 32-bit little-endian lanes."""
    key = (n, value)
    v = _lane_cache.get(key)
    if v is None:
        if len(_lane_cache) > 16:
            _lane_cache.clear()
        v = int.from_bytes(struct.pack("<I", value) * n, "little")
        _lane_cache[key] = v
    return v


def bf16_bits_from_f32_bits(u):
    """Reference rounding of one float32 bit pattern to bfloat16 (round to nearest, ties to even)."""
    if (u & 0x7F800000) == 0x7F800000 and (u & 0x007FFFFF):
        return 0x7FC0
    return ((u + 0x7FFF + ((u >> 16) & 1)) >> 16) & 0xFFFF


def f32_to_bf16(data):
    """float32 bytes -> bfloat16 bytes. All 32-bit lanes are rounded at once in one big integer; lanes cannot carry
    into each other unless a lane holds a NaN, and chunks holding Inf/NaN take the per-element path."""
    n = len(data) // 4
    if n == 0:
        return b""
    x = int.from_bytes(data, "little")
    if ((x & _lanes(n, 0x7F800000)) + _lanes(n, 0x00800000)) & _lanes(n, 0x80000000):
        words = struct.unpack(f"<{n}I", data)
        return struct.pack(f"<{n}H", *[bf16_bits_from_f32_bits(u) for u in words])
    y = x + _lanes(n, 0x7FFF) + ((x >> 16) & _lanes(n, 1))
    yb = y.to_bytes(4 * n, "little")
    out = bytearray(2 * n)
    out[0::2] = yb[2::4]
    out[1::2] = yb[3::4]
    return bytes(out)


# f32 -> f16: byte 3 of each little-endian f32 holds the sign and the exponent's top 7 bits; exponents 113..142 give a
# normal half (rounding may carry up to inf, as it should); 112 and 143 share a byte value with a good exponent.
_F16_CLASS = bytes((0 if 57 <= (b & 0x7F) <= 70 else 1 if (b & 0x7F) in (56, 71) else 2) for b in range(256))
_F16_SPECIAL = re.compile(b"[\x01\x02]")


def _f16_one(v):
    try:
        return struct.pack("<e", v)
    except OverflowError:
        return struct.pack("<e", math.copysign(math.inf, v))


def f32_to_f16(data):
    """float32 bytes -> float16 bytes, round to nearest even. Lanes whose result is a normal half are rounded all at once
    in one big integer; the others (zero, subnormal, overflow, inf, nan: rare in weights) one by one with struct."""
    n = len(data) // 4
    if n == 0:
        return b""
    cls = data[3::4].translate(_F16_CLASS)
    special = []
    for m in _F16_SPECIAL.finditer(cls):
        i = m.start()
        if m.group() == b"\x01":
            low = data[4 * i + 2] >> 7  # the exponent's lowest bit
            e = (((data[4 * i + 3] & 0x7F) << 1) | low)
            if 113 <= e <= 142:
                continue
        special.append(i)
    buf = data
    if special:
        buf = bytearray(data)
        for i in special:
            buf[4 * i: 4 * i + 4] = b"\x00\x00\x80\x3f"  # 1.0: keeps the big-integer lanes from borrowing
    x = int.from_bytes(buf, "little")
    a = x & _lanes(n, 0x7FFFFFFF)
    r = a - _lanes(n, 112 << 23) + _lanes(n, 0xFFF) + ((a >> 13) & _lanes(n, 1))
    h = ((r >> 13) & _lanes(n, 0x7FFF)) | ((x & _lanes(n, 0x80000000)) >> 16)
    hb = h.to_bytes(4 * n + 1, "little")
    out = bytearray(2 * n)
    out[0::2] = hb[0:4 * n:4]
    out[1::2] = hb[1:4 * n:4]
    if special:
        for i in special:
            out[2 * i: 2 * i + 2] = _f16_one(struct.unpack_from("<f", data, 4 * i)[0])
    return bytes(out)


def bf16_to_f32(data):
    n = len(data) // 2
    out = bytearray(4 * n)
    out[2::4] = data[0::2]
    out[3::4] = data[1::2]
    return bytes(out)


def _pack_saturating(code, values):
    try:
        return struct.pack(f"<{len(values)}{code}", *values)
    except OverflowError:
        parts = []
        for v in values:
            try:
                parts.append(struct.pack("<" + code, v))
            except OverflowError:  # finite but beyond the range: rounds to infinity
                parts.append(struct.pack("<" + code, math.copysign(math.inf, v)))
        return b"".join(parts)


def convert(data, src, dst):
    """Converts a buffer of `src` floats into `dst` floats (see the module docstring for the rounding)."""
    if src == dst:
        return data
    if src == "F32" and dst == "BF16":
        return f32_to_bf16(data)
    if src == "BF16" and dst == "F32":
        return bf16_to_f32(data)
    if src == "F32" and dst == "F16":
        return f32_to_f16(data)
    if src == "BF16":
        data, src = bf16_to_f32(data), "F32"
        if dst == "F32":
            return data
    if dst == "BF16":
        return f32_to_bf16(convert(data, src, "F32"))
    n = len(data) // ITEMSIZE[src]
    values = struct.unpack(f"<{n}{_STRUCT_CODE[src]}", data)
    return _pack_saturating(_STRUCT_CODE[dst], values)


def header_bytes(entries, metadata):
    """entries: [(name, dtype, shape, nbytes)] in file order -> (header bytes incl. length prefix, offsets)."""
    header = {}
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    offsets = []
    pos = 0
    for name, dtype, shape, nbytes in entries:
        if name == "__metadata__":
            raise ValueError("a tensor cannot be named __metadata__")
        header[name] = {"dtype": dtype, "shape": list(shape), "data_offsets": [pos, pos + nbytes]}
        offsets.append((pos, pos + nbytes))
        pos += nbytes
    text = json.dumps(header, separators=(",", ":"), ensure_ascii=True).encode("ascii")
    text += b" " * ((-len(text)) % 8)
    return struct.pack("<Q", len(text)) + text, offsets, pos


def read_header(path):
    """Parses a safetensors file's header -> (dict, data start). Used by the tests and by `info`."""
    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) != 8:
            raise ValueError(f"{path}: shorter than a safetensors header")
        (n,) = struct.unpack("<Q", head)
        raw = f.read(n)
        if len(raw) != n:
            raise ValueError(f"{path}: header of {n} bytes is truncated")
    return json.loads(raw.decode("utf-8")), 8 + n
