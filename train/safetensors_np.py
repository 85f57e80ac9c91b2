"""safetensors read/write with numpy and json only.

Layout: u64 little-endian header length n, then n bytes of JSON {name: {"dtype", "shape", "data_offsets": [a, b]},
"__metadata__": {str: str}}, then the data block; tensor bytes are data[a:b], row-major, little-endian.
"""

import hashlib
import json
import os
import struct

import numpy as np

DTYPES = {"F64": "<f8", "F32": "<f4", "F16": "<f2", "I64": "<i8", "I32": "<i4", "I16": "<i2", "I8": "i1",
          "U8": "u1", "BOOL": "?"}
NAMES = {np.dtype(v): k for k, v in DTYPES.items()}


class SafetensorsError(Exception):
    pass


def _header(f, path):
    """The JSON header of the open file f (positioned at 0), f left at the data block; SafetensorsError when it is
    malformed."""
    size = os.fstat(f.fileno()).st_size
    if size < 8:
        raise SafetensorsError(f"{path}: {size} bytes, too short for a safetensors header")
    (n,) = struct.unpack("<Q", f.read(8))
    if 8 + n > size:
        raise SafetensorsError(f"{path}: header length {n} exceeds the file size {size}")
    try:
        return json.loads(f.read(n))
    except ValueError as e:
        raise SafetensorsError(f"{path}: header is not JSON ({e})") from None


def sha256(path):
    """The file's SHA-256 (hex), read in 1 MiB blocks: the digest a model card and a results file name weights by."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def metadata(path):
    """The header's "__metadata__" ({str: str}; empty when absent), without reading the tensors."""
    with open(path, "rb") as f:
        return _header(f, path).get("__metadata__", {})


def read(path):
    """{name: numpy array} (BF16 widened to float32), in file order; raises SafetensorsError on a malformed file."""
    with open(path, "rb") as f:
        header = _header(f, path)
        data = memoryview(f.read())
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        dtype, shape, (a, b) = info["dtype"], info["shape"], info["data_offsets"]
        if not 0 <= a <= b <= len(data):
            raise SafetensorsError(f"{path}: tensor '{name}' offsets [{a}, {b}) outside the data ({len(data)} bytes)")
        if dtype == "BF16":
            raw = np.frombuffer(data[a:b], dtype="<u2").astype(np.uint32) << 16
            arr = raw.view(np.float32)
        elif dtype in DTYPES:
            arr = np.frombuffer(data[a:b], dtype=DTYPES[dtype])
        else:
            raise SafetensorsError(f"{path}: tensor '{name}' has unsupported dtype {dtype}")
        count = int(np.prod(shape)) if shape else 1
        if arr.size != count:
            raise SafetensorsError(f"{path}: tensor '{name}' holds {arr.size} values, shape {shape} needs {count}")
        out[name] = arr.reshape(shape).copy()
    return out


def write(path, tensors, metadata=None):
    """Writes {name: numpy array} in the given order (arrays made contiguous little-endian)."""
    header = {}
    chunks = []
    offset = 0
    for name, arr in tensors.items():
        arr = np.ascontiguousarray(arr)
        dt = arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype
        if np.dtype(dt) not in NAMES:
            raise SafetensorsError(f"tensor '{name}': dtype {arr.dtype} cannot be written")
        b = arr.astype(dt, copy=False).tobytes()
        header[name] = {"dtype": NAMES[np.dtype(dt)], "shape": list(arr.shape), "data_offsets": [offset, offset + len(b)]}
        chunks.append(b)
        offset += len(b)
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for b in chunks:
            f.write(b)
