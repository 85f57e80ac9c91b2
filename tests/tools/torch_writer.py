"""A minimal torch.save writer for the tests (standard library only): crafts checkpoints in both torch formats with
tensors at chosen storage offsets and strides, shared storages and any pickled object around them.

The pickles it writes reference the same globals torch writes (torch._utils._rebuild_tensor_v2, torch.<X>Storage,
collections.OrderedDict), through stand-in modules registered in sys.modules only while pickling.
"""

import collections
import contextlib
import io
import pickle
import struct
import sys
import types
import zipfile

_DTYPE_STORAGE = {"F64": "DoubleStorage", "F32": "FloatStorage", "F16": "HalfStorage", "BF16": "BFloat16Storage",
                  "I64": "LongStorage", "I32": "IntStorage", "U8": "ByteStorage", "BOOL": "BoolStorage"}
ITEMSIZE = {"F64": 8, "F32": 4, "F16": 2, "BF16": 2, "I64": 8, "I32": 4, "U8": 1, "BOOL": 1}


class Storage:
    def __init__(self, key, dtype, data):
        self.key = key
        self.dtype = dtype
        self.data = bytes(data)

    @property
    def numel(self):
        return len(self.data) // ITEMSIZE[self.dtype]


class Tensor:
    """A strided view of a Storage, pickled as torch pickles a tensor."""

    def __init__(self, storage, offset, shape, stride=None):
        if stride is None:
            stride, acc = [], 1
            for s in reversed(shape):
                stride.insert(0, acc)
                acc *= s
        self.storage = storage
        self.offset = offset
        self.shape = tuple(shape)
        self.stride = tuple(stride)

    def __reduce__(self):
        fake = sys.modules["torch._utils"]
        return (fake._rebuild_tensor_v2,
                (self.storage, self.offset, self.shape, self.stride, False, collections.OrderedDict()))


@contextlib.contextmanager
def _fake_torch():
    saved = {k: sys.modules.get(k) for k in ("torch", "torch._utils")}
    torch = types.ModuleType("torch")
    utils = types.ModuleType("torch._utils")

    def _rebuild_tensor_v2(*args):
        raise AssertionError("never called")

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2
    for name in _DTYPE_STORAGE.values():
        cls = type(name, (), {"__module__": "torch"})
        setattr(torch, name, cls)
    torch._utils = utils
    sys.modules["torch"] = torch
    sys.modules["torch._utils"] = utils
    try:
        yield torch
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


class _Pickler(pickle.Pickler):
    def __init__(self, file, torch, legacy, protocol=2):
        super().__init__(file, protocol=protocol)
        self.torch = torch
        self.legacy = legacy
        self.storages = collections.OrderedDict()

    def persistent_id(self, obj):
        if isinstance(obj, Storage):
            self.storages.setdefault(obj.key, obj)
            stype = getattr(self.torch, _DTYPE_STORAGE[obj.dtype])
            pid = ("storage", stype, obj.key, "cpu", obj.numel)
            return pid + (None,) if self.legacy else pid
        return None


def dumps(obj, legacy=False, protocol=2):
    """(pickle bytes, OrderedDict of the storages it references)."""
    with _fake_torch() as torch:
        buf = io.BytesIO()
        p = _Pickler(buf, torch, legacy, protocol)
        p.dump(obj)
        return buf.getvalue(), p.storages


def write_zip(path, obj, folder="archive", compression=zipfile.ZIP_STORED, extra_members=None, byteorder=None):
    data, storages = dumps(obj)
    with zipfile.ZipFile(path, "w", compression=compression) as z:
        z.writestr(f"{folder}/data.pkl", data)
        if byteorder is not None:
            z.writestr(f"{folder}/byteorder", byteorder)
        for key, s in storages.items():
            z.writestr(f"{folder}/data/{key}", s.data)
        z.writestr(f"{folder}/version", "3\n")
        for name, content in (extra_members or {}).items():
            z.writestr(name, content)


def write_legacy(path, obj):
    data, storages = dumps(obj, legacy=True)
    with open(path, "wb") as f:
        f.write(pickle.dumps(0x1950A86A20F9469CFC6C, protocol=2))
        f.write(pickle.dumps(1001, protocol=2))
        f.write(pickle.dumps({"protocol_version": 1001, "little_endian": True,
                              "type_sizes": {"short": 2, "int": 4, "long": 4}}, protocol=2))
        f.write(data)
        f.write(pickle.dumps(list(storages), protocol=2))
        for s in storages.values():
            f.write(struct.pack("<q", s.numel))
            f.write(s.data)


def read_safetensors(path):
    """[(name, dtype, shape, bytes)] in file order, and the metadata."""
    import json
    with open(path, "rb") as f:
        raw = f.read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    meta = header.pop("__metadata__", {})
    base = 8 + n
    out = []
    for name, v in header.items():
        b, e = v["data_offsets"]
        out.append((name, v["dtype"], tuple(v["shape"]), raw[base + b: base + e]))
    return out, meta
