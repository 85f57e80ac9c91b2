"""Reading PyTorch checkpoints (torch.save files) without torch, without executing anything.

Contract: open_checkpoint(path) -> Checkpoint, where
  * checkpoint.obj is the unpickled object tree made of plain Python values (dict, OrderedDict, list, tuple, str,
    numbers, bool, None), inert stand-ins for configuration objects (omegaconf containers become plain dicts/lists
    via plain_config()), and TensorRef leaves for tensors;
  * a TensorRef carries dtype, shape, strides and the element offset into a StorageRef; no tensor data is read;
  * checkpoint.source reads raw storage bytes slice by slice: source.read(storage, byte_offset, nbytes).
Both torch formats are read: the zip archive of torch >= 1.6 (<folder>/data.pkl, <folder>/data/<key>,
<folder>/version, optional <folder>/byteorder and <folder>/.data/serialization_id; any folder name) and the legacy
pre-1.6 stream (magic number, protocol version, sys info, object pickle, storage key list, raw storages, each
preceded by its int64 element count).

Safety: the unpickler resolves only the globals listed in _ALLOWED (each mapped to a function or inert class of this
module, never to the real import) and refuses every other global with CheckpointError naming it.
Errors: every fault raises CheckpointError with a one-line message that says what was expected and what came.
"""

import collections
import io
import os
import pickle
import struct
import zipfile
import zlib


class CheckpointError(Exception):
    """A checkpoint that cannot be read; the message is one line, naming the file part and the fault."""


# torch storage class name -> (safetensors dtype, element size in bytes)
STORAGE_DTYPES = {
    "DoubleStorage": ("F64", 8),
    "FloatStorage": ("F32", 4),
    "HalfStorage": ("F16", 2),
    "BFloat16Storage": ("BF16", 2),
    "LongStorage": ("I64", 8),
    "IntStorage": ("I32", 4),
    "ShortStorage": ("I16", 2),
    "CharStorage": ("I8", 1),
    "ByteStorage": ("U8", 1),
    "BoolStorage": ("BOOL", 1),
    "UntypedStorage": ("U8", 1),
}

_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
_LEGACY_PROTOCOL = 1001


class StorageType:
    """Stand-in for torch.<X>Storage classes (only their name matters)."""

    def __init__(self, name):
        if name not in STORAGE_DTYPES:
            raise CheckpointError(f"unsupported storage type torch.{name} (supported: "
                                  + ", ".join(sorted(STORAGE_DTYPES)) + ")")
        self.name = name
        self.dtype, self.itemsize = STORAGE_DTYPES[name]

    def __repr__(self):
        return f"torch.{self.name}"


class StorageRef:
    """One storage of the checkpoint: key in the archive, element type, element count, element offset into the
    stored blob (non-zero only for legacy storage views)."""

    def __init__(self, key, stype, numel, elem_offset=0):
        self.key = key
        self.stype = stype
        self.numel = numel
        self.elem_offset = elem_offset

    @property
    def dtype(self):
        return self.stype.dtype

    @property
    def itemsize(self):
        return self.stype.itemsize

    def __repr__(self):
        return f"StorageRef({self.key!r}, {self.stype!r}, numel={self.numel})"


class TensorRef:
    """A tensor as a strided view of a storage; nothing is read until the writer asks for it."""

    def __init__(self, storage, offset, shape, stride):
        self.storage = storage
        self.offset = offset  # in elements
        self.shape = shape
        self.stride = stride

    @property
    def dtype(self):
        return self.storage.dtype

    @property
    def itemsize(self):
        return self.storage.itemsize

    @property
    def numel(self):
        n = 1
        for s in self.shape:
            n *= s
        return n

    @property
    def nbytes(self):
        return self.numel * self.itemsize

    def is_contiguous(self):
        expected = 1
        for size, st in zip(reversed(self.shape), reversed(self.stride)):
            if size != 1 and st != expected:
                return False
            expected *= size
        return True

    def extent(self):
        """Element range [first, last + 1) of the storage that the view touches (empty tensors touch nothing)."""
        if self.numel == 0:
            return (self.offset, self.offset)
        last = self.offset + sum((size - 1) * st for size, st in zip(self.shape, self.stride))
        return (self.offset, last + 1)

    def __repr__(self):
        return f"TensorRef({self.dtype}, shape={list(self.shape)}, stride={list(self.stride)}, offset={self.offset})"


# ---- inert stand-ins for the non-tensor objects a checkpoint holds ---------------------------------------------


class Inert:
    """Stand-in for a whitelisted class: remembers its constructor arguments and its pickled state, runs nothing."""

    qualname = "?"

    def __init__(self, *args, **kwargs):
        self.args = args
        self.kwargs = kwargs
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def __repr__(self):
        return f"<{self.qualname}>"


def _inert_class(qualname):
    return type("Inert_" + qualname.replace(".", "_"), (Inert,), {"qualname": qualname})


class _Sentinel:
    def __init__(self, qualname):
        self.qualname = qualname

    def __repr__(self):
        return self.qualname


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False, backward_hooks=None,
                       metadata=None):
    if not isinstance(storage, StorageRef):
        raise CheckpointError(f"tensor rebuild got {type(storage).__name__} instead of a storage reference")
    for what, value in (("size", size), ("stride", stride)):
        if not isinstance(value, (tuple, list)) or not all(isinstance(v, int) and v >= 0 for v in value):
            raise CheckpointError(f"tensor {what} must be a tuple of non-negative integers, got {value!r}")
    if len(size) != len(stride):
        raise CheckpointError(f"tensor size {tuple(size)} and stride {tuple(stride)} have different ranks")
    if not isinstance(storage_offset, int) or storage_offset < 0:
        raise CheckpointError(f"tensor storage offset must be a non-negative integer, got {storage_offset!r}")
    t = TensorRef(storage, storage_offset, tuple(size), tuple(stride))
    first, end = t.extent()
    if end > storage.numel:
        raise CheckpointError(f"tensor {list(size)} (stride {list(stride)}, offset {storage_offset}) reaches element "
                              f"{end} of storage '{storage.key}' which has only {storage.numel} elements")
    return t


def _rebuild_tensor(storage, storage_offset, size, stride):
    return _rebuild_tensor_v2(storage, storage_offset, size, stride)


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None, state=None):
    return data


def _rebuild_from_type_v2(func, new_type, args, state):
    if func not in (_rebuild_tensor_v2, _rebuild_tensor, _rebuild_parameter):
        raise CheckpointError("_rebuild_from_type_v2 with a function other than a tensor rebuild")
    return func(*args)


def _defaultdict(default_factory=None, *args):
    # A plain dict: the factory (whatever it is) is never called.
    return dict(*args)


def _ordered_dict(*args):
    return collections.OrderedDict(*args)


def _torch_size(dims=()):
    return tuple(dims)


def _path_parts(*parts):
    return "/".join(str(p) for p in parts)


# Python 2 module names that pickle protocol 2 writes for builtins.
_MODULE_ALIASES = {"__builtin__": "builtins", "copy_reg": "copyreg"}

_SAFE_BUILTINS = {
    "dict": dict, "list": list, "tuple": tuple, "set": set, "frozenset": frozenset,
    "int": int, "long": int, "float": float, "complex": complex, "str": str, "unicode": str,
    "bytes": bytes, "bytearray": bytearray, "bool": bool, "slice": slice, "object": object,
}

_OMEGACONF_CLASSES = [
    "omegaconf.dictconfig.DictConfig", "omegaconf.listconfig.ListConfig",
    "omegaconf.base.ContainerMetadata", "omegaconf.base.Metadata", "omegaconf.base.Node",
    "omegaconf.base.Container", "omegaconf.basecontainer.BaseContainer",
    "omegaconf.nodes.AnyNode", "omegaconf.nodes.StringNode", "omegaconf.nodes.IntegerNode",
    "omegaconf.nodes.FloatNode", "omegaconf.nodes.BooleanNode", "omegaconf.nodes.EnumNode",
    "omegaconf.nodes.BytesNode", "omegaconf.nodes.PathNode", "omegaconf.nodes.ValueNode",
    "omegaconf.nodes.InterpolationResultNode",
    "argparse.Namespace",
    "numpy.core.multiarray.scalar", "numpy.dtype", "numpy._core.multiarray.scalar",
]

_ALLOWED = {}
for _name, _obj in _SAFE_BUILTINS.items():
    _ALLOWED[("builtins", _name)] = _obj
for _q in _OMEGACONF_CLASSES:
    _m, _, _n = _q.rpartition(".")
    _ALLOWED[(_m, _n)] = _inert_class(_q)
for _storage in STORAGE_DTYPES:
    _ALLOWED[("torch", _storage)] = _storage
    _ALLOWED[("torch.storage", _storage)] = _storage
_ALLOWED.update({
    ("collections", "OrderedDict"): _ordered_dict,
    ("collections", "defaultdict"): _defaultdict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_tensor"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("torch._tensor", "_rebuild_from_type_v2"): _rebuild_from_type_v2,
    ("torch", "Size"): _torch_size,
    ("torch", "Tensor"): _Sentinel("torch.Tensor"),
    ("torch.nn.parameter", "Parameter"): _Sentinel("torch.nn.parameter.Parameter"),
    ("typing", "Any"): _Sentinel("typing.Any"),
    ("typing", "Optional"): _Sentinel("typing.Optional"),
    ("typing", "Union"): _Sentinel("typing.Union"),
    ("pathlib", "PosixPath"): _path_parts,
    ("pathlib", "WindowsPath"): _path_parts,
})


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file, what, persistent, extra):
        super().__init__(file, encoding="utf-8")
        self._what = what
        self._persistent = persistent
        self._extra = extra or {}

    def find_class(self, module, name):
        module = _MODULE_ALIASES.get(module, module)
        target = _ALLOWED.get((module, name)) or self._extra.get((module, name))
        if target is None:
            raise CheckpointError(f"{self._what} asks for the global '{module}.{name}', which a checkpoint does not "
                                  "need; refusing to load it (only tensors, collections and config objects are allowed; "
                                  f"if it only decorates the config, --allow-global {module}.{name} reads it as inert "
                                  "data, calling nothing)")
        if isinstance(target, str):  # a storage class: a marker resolved by persistent_load
            return StorageType(target)
        return target

    def persistent_load(self, pid):
        if self._persistent is None:
            raise CheckpointError(f"{self._what} holds a persistent reference where none is allowed")
        return self._persistent(pid)


def _unpickle(file, what, persistent=None, extra=None):
    try:
        return _RestrictedUnpickler(file, what, persistent, extra).load()
    except CheckpointError as e:
        if str(e).startswith(what.split(":")[0].split(" (")[0]):
            raise
        raise CheckpointError(f"{what}: {e}") from None
    except RecursionError:
        raise CheckpointError(f"{what} is nested too deeply") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, KeyError, IndexError, AttributeError,
            OverflowError, MemoryError, UnicodeDecodeError, struct.error) as e:
        raise CheckpointError(f"{what} is not a valid pickle: {type(e).__name__}: {e}") from None


def _storage_from_pid(pid, what):
    if not isinstance(pid, tuple) or len(pid) < 5:
        raise CheckpointError(f"{what}: persistent id {pid!r} is not a storage reference "
                              "('storage', type, key, location, size)")
    tag = pid[0].decode("ascii", "replace") if isinstance(pid[0], bytes) else pid[0]
    if tag != "storage":
        raise CheckpointError(f"{what}: persistent id of kind {tag!r}, expected 'storage'")
    stype, key, _location, numel = pid[1], pid[2], pid[3], pid[4]
    if not isinstance(stype, StorageType):
        raise CheckpointError(f"{what}: storage reference with type {stype!r}, expected a torch.*Storage class")
    if isinstance(key, bytes):
        key = key.decode("utf-8", "replace")
    if not isinstance(key, str) or not key or "/" in key or "\\" in key or key in (".", ".."):
        raise CheckpointError(f"{what}: invalid storage key {key!r}")
    if not isinstance(numel, int) or numel < 0:
        raise CheckpointError(f"{what}: storage '{key}' has invalid size {numel!r}")
    return stype, key, numel


# ---- storage sources ---------------------------------------------------------------------------------------------


class _ZipSource:
    """Raw storages of a zip checkpoint: member <prefix>data/<key>. Stored members are read directly from the file
    at their data offset (no decompression, random access); compressed ones through zipfile."""

    kind = "zip"

    def __init__(self, path, zf, prefix):
        self.path = path
        self.zf = zf
        self.prefix = prefix
        self.file = open(path, "rb")
        self.file_size = os.fstat(self.file.fileno()).st_size
        self._members = {}
        self._open = None
        self._open_key = None
        self.verified = set()

    def close(self):
        if self._open is not None:
            self._open.close()
        self.file.close()
        self.zf.close()

    def _member(self, key):
        m = self._members.get(key)
        if m is not None:
            return m
        name = self.prefix + "data/" + key
        try:
            info = self.zf.getinfo(name)
        except KeyError:
            raise CheckpointError(f"{self.path}: archive member '{name}' (a tensor storage) is missing") from None
        data_start = None
        if info.compress_type == zipfile.ZIP_STORED:
            self.file.seek(info.header_offset)
            local = self.file.read(30)
            if len(local) != 30 or local[:4] != b"PK\x03\x04":
                raise CheckpointError(f"{self.path}: corrupt local header of '{name}'")
            name_len, extra_len = struct.unpack("<HH", local[26:30])
            data_start = info.header_offset + 30 + name_len + extra_len
            if data_start + info.file_size > self.file_size:
                raise CheckpointError(f"{self.path}: storage '{name}' is truncated: it needs bytes up to "
                                      f"{data_start + info.file_size}, the file has {self.file_size}")
        m = (info, data_start)
        self._members[key] = m
        return m

    def size(self, key):
        return self._member(key)[0].file_size

    def read(self, key, offset, nbytes):
        info, data_start = self._member(key)
        if offset < 0 or offset + nbytes > info.file_size:
            raise CheckpointError(f"{self.path}: storage '{info.filename}' is truncated: a tensor needs bytes "
                                  f"[{offset}, {offset + nbytes}) of it, the archive holds {info.file_size}")
        if data_start is not None:
            self.file.seek(data_start + offset)
            data = self.file.read(nbytes)
        else:
            # compressed member: keep one decompressing reader open, so that reading a member front to back is linear
            # (zipfile seeks forward by decompressing from the current position, backward from the start)
            if self._open_key != key:
                if self._open is not None:
                    self._open.close()
                self._open = self.zf.open(info)
                self._open_key = key
            try:
                self._open.seek(offset)
                data = self._open.read(nbytes)
            except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as e:
                raise CheckpointError(f"{self.path}: storage '{info.filename}' cannot be decompressed: {e}") from None
        if len(data) != nbytes:
            raise CheckpointError(f"{self.path}: storage '{info.filename}' is truncated at byte {offset + len(data)}")
        return data

    def crc_expected(self, key):
        return self._member(key)[0].CRC

    def verify(self, key, chunk=1 << 22):
        """Checks the CRC-32 of a storage member against the archive's directory (once per key)."""
        if key in self.verified:
            return
        info, _ = self._member(key)
        crc = 0
        pos = 0
        while pos < info.file_size:
            n = min(chunk, info.file_size - pos)
            crc = zlib.crc32(self.read(key, pos, n), crc)
            pos += n
        self.check_crc(key, crc)

    def check_crc(self, key, crc):
        info, _ = self._member(key)
        if crc != info.CRC:
            raise CheckpointError(f"{self.path}: storage '{info.filename}' is corrupt (CRC-32 {crc:08x}, "
                                  f"the archive says {info.CRC:08x})")
        self.verified.add(key)


class _LegacySource:
    """Raw storages of a legacy (pre-1.6) checkpoint: each at a file offset after its int64 element count."""

    kind = "legacy"

    def __init__(self, path, file, offsets):
        self.path = path
        self.file = file
        self.offsets = offsets  # key -> (data offset, nbytes)
        self.verified = set(offsets)  # no checksums in this format

    def close(self):
        self.file.close()

    def size(self, key):
        if key not in self.offsets:
            raise CheckpointError(f"{self.path}: storage '{key}' is not in the file's storage list")
        return self.offsets[key][1]

    def read(self, key, offset, nbytes):
        start, size = self.offsets[key]
        if offset < 0 or offset + nbytes > size:
            raise CheckpointError(f"{self.path}: storage '{key}' is truncated: a tensor needs bytes "
                                  f"[{offset}, {offset + nbytes}) of it, the file holds {size}")
        self.file.seek(start + offset)
        data = self.file.read(nbytes)
        if len(data) != nbytes:
            raise CheckpointError(f"{self.path}: storage '{key}' is truncated at byte {offset + len(data)}")
        return data

    def crc_expected(self, key):
        return None

    def verify(self, key, chunk=0):
        return

    def check_crc(self, key, crc):
        return


class Checkpoint:
    def __init__(self, path, obj, source, info):
        self.path = path
        self.obj = obj
        self.source = source
        self.info = info  # format facts: kind, archive folder, version, byteorder

    def close(self):
        self.source.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _ExactReader:
    """File wrapper with read/readline only, so that the unpickler consumes exactly one pickle (no read-ahead)."""

    def __init__(self, f):
        self._f = f

    def read(self, n=-1):
        return self._f.read(n)

    def readline(self):
        return self._f.readline()

    def readinto(self, b):
        return self._f.readinto(b)


def inert_globals(names):
    """{(module, name): inert stand-in} for user-allowed 'module.name' globals (read as data, never called)."""
    extra = {}
    for q in names or ():
        module, _, name = q.rpartition(".")
        if not module or not name:
            raise CheckpointError(f"--allow-global {q!r}: expected MODULE.NAME, e.g. hydra.types.TargetConf")
        extra[(module, name)] = _inert_class(q)
    return extra


def open_checkpoint(path, allow_globals=()):
    """Opens a torch.save file of either format; raises CheckpointError on anything else. allow_globals: extra
    'module.name' globals to read as inert stand-ins (their constructor is never called)."""
    extra = inert_globals(allow_globals)
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        raise CheckpointError(f"cannot read {path}: {e.strerror}") from None
    if head[:2] == b"PK":
        return _open_zip(path, extra)
    if head[:1] == b"\x80" and len(head) >= 2 and 2 <= head[1] <= 5:
        return _open_legacy(path, extra)
    if not head:
        raise CheckpointError(f"{path} is empty, expected a PyTorch checkpoint")
    raise CheckpointError(f"{path} is not a PyTorch checkpoint: expected a zip archive (torch.save) or a legacy "
                          f"pickle stream, the file starts with bytes {head.hex()}")


def _open_zip(path, extra=None):
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile as e:
        raise CheckpointError(f"{path} is not a readable zip archive (truncated or corrupt?): {e}") from None
    except OSError as e:
        raise CheckpointError(f"cannot read {path}: {e}") from None
    try:
        names = zf.namelist()
        pkls = [n for n in names if n == "data.pkl" or (n.endswith("/data.pkl") and n.count("/") == 1)]
        if not pkls:
            raise CheckpointError(f"{path}: zip archive without a data.pkl member, so not a torch.save checkpoint "
                                  f"(members: {', '.join(names[:5])}{', ...' if len(names) > 5 else ''})")
        if len(pkls) > 1:
            raise CheckpointError(f"{path}: zip archive with several data.pkl members ({', '.join(pkls)})")
        prefix = pkls[0][: -len("data.pkl")]
        info = {"format": "zip", "archive_folder": prefix.rstrip("/")}
        for meta in ("version", ".data/version"):
            if prefix + meta in names:
                raw = zf.read(prefix + meta).decode("ascii", "replace").strip()
                info["version"] = raw
                break
        byteorder = "little"
        if prefix + "byteorder" in names:
            byteorder = zf.read(prefix + "byteorder").decode("ascii", "replace").strip()
        info["byteorder"] = byteorder
        if byteorder != "little":
            raise CheckpointError(f"{path}: storages are stored {byteorder}-endian; only little-endian checkpoints "
                                  "are supported")
        try:
            data = zf.read(pkls[0])
        except (zipfile.BadZipFile, zlib.error, OSError, EOFError) as e:
            raise CheckpointError(f"{path}: cannot read '{pkls[0]}': {e}") from None
        source = _ZipSource(path, zf, prefix)
    except BaseException:
        zf.close()
        raise
    storages = {}

    def persistent(pid):
        stype, key, numel = _storage_from_pid(pid, f"{path}:{pkls[0]}")
        ref = storages.get((key, stype.name))
        if ref is None:
            ref = StorageRef(key, stype, numel)
            storages[(key, stype.name)] = ref
        return ref

    try:
        obj = _unpickle(io.BytesIO(data), f"{path}:{pkls[0]}", persistent, extra)
        for ref in storages.values():
            need = ref.numel * ref.itemsize
            have = source.size(ref.key)
            if have < need:
                raise CheckpointError(f"{path}: storage '{prefix}data/{ref.key}' is truncated: {ref.numel} "
                                      f"{ref.dtype} elements need {need} bytes, the archive holds {have}")
    except BaseException:
        source.close()
        raise
    return Checkpoint(path, obj, source, info)


def _open_legacy(path, extra=None):
    f = open(path, "rb")
    try:
        reader = _ExactReader(f)
        magic = _unpickle(reader, f"{path} (legacy header)")
        if magic != _LEGACY_MAGIC:
            raise CheckpointError(f"{path} starts with a pickle but not with torch's legacy magic number, so it is "
                                  "neither a zip checkpoint nor a legacy torch.save file")
        protocol = _unpickle(reader, f"{path} (legacy header)")
        if protocol != _LEGACY_PROTOCOL:
            raise CheckpointError(f"{path}: legacy protocol version {protocol!r}, expected {_LEGACY_PROTOCOL}")
        sys_info = _unpickle(reader, f"{path} (legacy sys info)")
        if not isinstance(sys_info, dict) or sys_info.get("little_endian") is not True:
            raise CheckpointError(f"{path}: legacy checkpoint written on a big-endian machine (or without byte-order "
                                  "information); only little-endian files are supported")
        refs = {}

        def persistent(pid):
            stype, key, numel = _storage_from_pid(pid, f"{path} (legacy object)")
            view = pid[5] if len(pid) > 5 else None
            root = refs.get(key)
            if root is None:
                root = StorageRef(key, stype, numel)
                refs[key] = root
            elif root.stype.name != stype.name:
                raise CheckpointError(f"{path}: legacy storage '{key}' is referenced as {root.stype!r} and {stype!r}")
            if view is None:
                return root
            if (not isinstance(view, tuple) or len(view) != 3 or not all(isinstance(v, (int, str)) for v in view)):
                raise CheckpointError(f"{path}: invalid legacy storage view {view!r}")
            _view_key, view_offset, view_size = view
            if not (isinstance(view_offset, int) and isinstance(view_size, int) and view_offset >= 0
                    and view_size >= 0 and view_offset + view_size <= numel):
                raise CheckpointError(f"{path}: legacy storage view {view!r} outside storage '{key}' ({numel} elements)")
            return StorageRef(key, stype, view_size, view_offset)

        obj = _unpickle(reader, f"{path} (legacy object)", persistent, extra)
        keys = _unpickle(reader, f"{path} (legacy storage list)")
        if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
            raise CheckpointError(f"{path}: legacy storage list is not a list of keys")
        file_size = os.fstat(f.fileno()).st_size
        pos = f.tell()
        offsets = {}
        for key in keys:
            root = refs.get(key)
            if root is None:
                raise CheckpointError(f"{path}: legacy storage '{key}' is listed but never referenced")
            head = f.read(8)
            if len(head) != 8:
                raise CheckpointError(f"{path}: legacy storage '{key}' is truncated (file ends at byte {file_size})")
            (numel,) = struct.unpack("<q", head)
            if numel != root.numel:
                raise CheckpointError(f"{path}: legacy storage '{key}' holds {numel} elements, the object says "
                                      f"{root.numel}")
            nbytes = numel * root.itemsize
            start = pos + 8
            if start + nbytes > file_size:
                raise CheckpointError(f"{path}: legacy storage '{key}' is truncated: it needs bytes up to "
                                      f"{start + nbytes}, the file has {file_size}")
            offsets[key] = (start, nbytes)
            pos = start + nbytes
            f.seek(pos)
        missing = [k for k in refs if k not in offsets]
        if missing:
            raise CheckpointError(f"{path}: legacy storages {missing[:3]} are referenced but not stored")
        return Checkpoint(path, obj, _LegacySource(path, f, offsets),
                          {"format": "legacy", "protocol_version": protocol})
    except BaseException:
        f.close()
        raise


# ---- turning the object tree into plain data -----------------------------------------------------------------------


def plain_config(obj, depth=0):
    """Converts omegaconf stand-ins (and argparse.Namespace) into plain dicts/lists of plain values."""
    if depth > 100:
        raise CheckpointError("configuration object nested too deeply")
    if isinstance(obj, Inert):
        q = obj.qualname
        state = obj.state
        if q.endswith("DictConfig") or q.endswith("ListConfig"):
            content = state.get("_content") if isinstance(state, dict) else None
            if isinstance(content, dict):
                return {str(k): plain_config(v, depth + 1) for k, v in content.items()}
            if isinstance(content, (list, tuple)):
                return [plain_config(v, depth + 1) for v in content]
            return content if isinstance(content, str) or content is None else None
        if ".nodes." in q:
            return plain_config(state.get("_val") if isinstance(state, dict) else None, depth + 1)
        if q == "argparse.Namespace":
            return {str(k): plain_config(v, depth + 1) for k, v in (state or {}).items()} if isinstance(state, dict) else {}
        return obj
    if isinstance(obj, dict):
        return {k: plain_config(v, depth + 1) for k, v in obj.items()}
    if isinstance(obj, list):
        return [plain_config(v, depth + 1) for v in obj]
    if isinstance(obj, tuple):
        return tuple(plain_config(v, depth + 1) for v in obj)
    return obj


def state_dict_of(checkpoint):
    """The 'model' entry as an ordered {name: TensorRef}, 'module.' prefix stripped."""
    obj = checkpoint.obj
    if not isinstance(obj, dict):
        raise CheckpointError(f"{checkpoint.path}: the checkpoint is a {type(obj).__name__}, expected a dict with a "
                              "'model' entry")
    if "model" not in obj:
        keys = ", ".join(repr(k) for k in list(obj)[:8])
        raise CheckpointError(f"{checkpoint.path}: no 'model' entry in the checkpoint (its keys: {keys})")
    model = obj["model"]
    if not isinstance(model, dict):
        raise CheckpointError(f"{checkpoint.path}: 'model' is a {type(model).__name__}, expected a state dict")
    if not model:
        raise CheckpointError(f"{checkpoint.path}: 'model' is an empty state dict")
    out = collections.OrderedDict()
    strip = all(isinstance(k, str) and k.startswith("module.") for k in model)
    for name, value in model.items():
        if not isinstance(name, str):
            raise CheckpointError(f"{checkpoint.path}: state dict key {name!r} is not a string")
        if not isinstance(value, TensorRef):
            raise CheckpointError(f"{checkpoint.path}: state dict entry '{name}' is a {type(value).__name__}, "
                                  "expected a tensor")
        key = name[len("module."):] if strip else name
        if key in out:
            raise CheckpointError(f"{checkpoint.path}: state dict entry '{key}' appears twice")
        out[key] = value
    return out


def model_string_of(checkpoint):
    """args.model of the checkpoint (an omegaconf DictConfig or argparse Namespace), or None."""
    obj = checkpoint.obj
    if not isinstance(obj, dict) or "args" not in obj:
        return None
    args = plain_config(obj["args"])
    if isinstance(args, dict):
        value = args.get("model")
        return value if isinstance(value, str) else None
    return None


def is_float_dtype(dtype):
    return dtype in ("F64", "F32", "F16", "BF16")


__all__ = ["CheckpointError", "Checkpoint", "TensorRef", "StorageRef", "open_checkpoint", "state_dict_of",
           "model_string_of", "plain_config", "is_float_dtype", "STORAGE_DTYPES"]

