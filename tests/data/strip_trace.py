#!/usr/bin/env python3
"""Rewrite a safetensors trace without its per-pixel head outputs (python3 stdlib only).

Drops every tensor whose name ends in .out.pts3d_in_self_view, .out.pts3d_in_other_view, .out.conf_self, .out.conf or
.out.rgb; keeps everything else (and __metadata__) byte-identical in content and order.

usage: strip_trace.py IN.safetensors OUT.safetensors
"""
import json
import struct
import sys

DROP = (".out.pts3d_in_self_view", ".out.pts3d_in_other_view", ".out.conf_self", ".out.conf", ".out.rgb")


def main(src, dst):
    with open(src, "rb") as f:
        blob = f.read()
    (n,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8:8 + n])
    data = blob[8 + n:]
    out_header, chunks, off = {}, [], 0
    if "__metadata__" in header:
        out_header["__metadata__"] = header["__metadata__"]
    for name, t in header.items():
        if name == "__metadata__" or name.endswith(DROP):
            continue
        b, e = t["data_offsets"]
        chunks.append(data[b:e])
        out_header[name] = {"dtype": t["dtype"], "shape": t["shape"], "data_offsets": [off, off + (e - b)]}
        off += e - b
    text = json.dumps(out_header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    with open(dst, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for c in chunks:
            f.write(c)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
