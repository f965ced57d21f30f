"""Builders of hostile files for the reader tests: zip archives with chosen
declared sizes and compressed streams (zip64 where needed), deflate bombs
built without compressing gigabytes, .npy members with chosen headers."""

import json
import struct
import zlib

import numpy as np

_DEFLATED, _STORED = 8, 0


def npy_header(shape, descr="<i8", fortran=False, version=(1, 0)):
    """The .npy header bytes (magic, version, length, dict) NumPy would write."""
    d = "{'descr': %r, 'fortran_order': %r, 'shape': %r, }" % (descr, fortran, tuple(shape))
    lenfmt = "<H" if version[0] == 1 else "<I"
    pre = 6 + 2 + struct.calcsize(lenfmt)
    pad = (-(pre + len(d) + 1)) % 64
    text = (d + " " * pad + "\n").encode("latin1")
    return b"\x93NUMPY" + bytes(version) + struct.pack(lenfmt, len(text)) + text


def npy_bytes(a):
    a = np.asarray(a)
    if a.dtype.kind == "c" or a.dtype.kind in "iufb":
        descr = np.lib.format.dtype_to_descr(a.dtype)
    else:
        raise ValueError(a.dtype)
    return npy_header(a.shape, descr, a.flags.f_contiguous and not a.flags.c_contiguous) \
        + a.tobytes(order="A")


def deflate(data):
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    return c.compress(data) + c.flush()


def deflate_bomb(prefix, zeros):
    """A raw deflate stream of ``prefix`` then ``zeros`` zero bytes, built from
    one compressed MiB repeated (a full flush makes every MiB compress alike):
    gigabytes of zeros in milliseconds, about zeros / 1000 bytes long."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    out = [c.compress(prefix), c.flush(zlib.Z_FULL_FLUSH)]
    mib = 1 << 20
    first = c.compress(bytes(mib)) + c.flush(zlib.Z_FULL_FLUSH)
    again = c.compress(bytes(mib)) + c.flush(zlib.Z_FULL_FLUSH)
    full, rest = divmod(zeros, mib)
    if full:
        out.append(first)
        out.append(again * (full - 1))
    if rest:
        out.append(c.compress(bytes(rest)) + c.flush(zlib.Z_FULL_FLUSH))
    out.append(c.flush(zlib.Z_FINISH))
    return b"".join(out)


def member(name, data=None, *, compressed=None, method=_DEFLATED, file_size=None, crc=None):
    """One zip member: ``data`` (compressed here unless ``method`` is stored),
    or ready ``compressed`` bytes with a declared ``file_size`` and ``crc``
    (an unknown CRC is written as 0: a reader may only find out after
    inflating the whole member, which is what must not happen)."""
    if compressed is None:
        compressed = deflate(data) if method == _DEFLATED else data
        file_size = len(data) if file_size is None else file_size
        crc = zlib.crc32(data) if crc is None else crc
    return dict(name=name.encode(), compressed=compressed, method=method,
                file_size=file_size, crc=0 if crc is None else crc)


def zip_archive(members, *, entries=None):
    """A zip archive of ``members`` (from :func:`member`), zip64 fields for
    sizes or offsets past 4 GiB; ``entries`` overrides the end record's count."""
    out, central = bytearray(), bytearray()
    for m in members:
        offset = len(out)
        big = m["file_size"] >= 0xFFFFFFFF or len(m["compressed"]) >= 0xFFFFFFFF
        extra = struct.pack("<HHQQ", 1, 16, m["file_size"], len(m["compressed"])) if big else b""
        sizes = (0xFFFFFFFF, 0xFFFFFFFF) if big else (len(m["compressed"]), m["file_size"])
        version = 45 if big else 20
        out += struct.pack("<4s5H3L2H", b"PK\x03\x04", version, 0, m["method"], 0, 0x21,
                           m["crc"], *sizes, len(m["name"]), len(extra)) + m["name"] + extra
        out += m["compressed"]
        central += struct.pack("<4s6H3L5H2L", b"PK\x01\x02", version, version, 0, m["method"],
                               0, 0x21, m["crc"], *sizes, len(m["name"]), len(extra), 0, 0, 0,
                               0, offset) + m["name"] + extra
    n = len(members) if entries is None else entries
    cd_offset = len(out)
    out += central
    out += struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, min(n, 0xFFFF), min(n, 0xFFFF),
                       len(central), cd_offset, 0)
    return bytes(out)


def npz_members(words, grid_shape, origin=(0.0, 0.0, 0.0), pitch=(1.0, 1.0, 1.0), version=1,
                replace=None):
    """The five members of a hivox .npz as ``{key: .npy bytes}``; ``replace``
    (``{key: .npy bytes or None}``) swaps in a member's bytes or drops it."""
    out = {"words": npy_bytes(np.ascontiguousarray(words, np.uint32)),
           "shape": npy_bytes(np.asarray(grid_shape, np.int64)),
           "origin": npy_bytes(np.asarray(origin, np.float64)),
           "pitch": npy_bytes(np.asarray(pitch, np.float64)),
           "format_version": npy_bytes(np.int64(version))}
    for k, v in (replace or {}).items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = v
    return out


def npz_file(members, **zip_options):
    return zip_archive([member(k + ".npy", v) for k, v in members.items()], **zip_options)


def glb(gltf, binary=b""):
    """A binary glTF: the JSON chunk (padded with spaces) and a BIN chunk."""
    js = json.dumps(gltf).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<I4s", len(js), b"JSON") + js
    if binary:
        body += struct.pack("<I4s", len(binary), b"BIN\0") + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def glb_triangle(count=3, buffer_view=True, uri=None):
    """A one-triangle GLB whose position accessor claims ``count`` vertices
    (from a buffer view, or bufferless: all zeros by the glTF rule)."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes()
    idx = np.array([0, 1, 2], np.uint32).tobytes()
    buffer = {"byteLength": len(pos) + len(idx)}
    if uri is not None:
        buffer["uri"] = uri
    accessor = {"componentType": 5126, "count": count, "type": "VEC3",
                "min": [0, 0, 0], "max": [1, 1, 0]}
    if buffer_view:
        accessor["bufferView"] = 0
    gltf = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
            "buffers": [buffer],
            "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(pos)},
                            {"buffer": 0, "byteOffset": len(pos), "byteLength": len(idx)}],
            "accessors": [accessor, {"bufferView": 1, "componentType": 5125, "count": 3,
                                     "type": "SCALAR"}]}
    return glb(gltf, b"" if uri is not None else pos + idx)


def gzip_stream(raw_deflate, data=None):
    """A gzip member around a raw deflate stream (CRC and size of ``data``
    when given, else 0: a bomb's trailer is never reached)."""
    crc, size = (zlib.crc32(data), len(data)) if data is not None else (0, 0)
    return (b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\xff" + raw_deflate
            + struct.pack("<II", crc, size & 0xFFFFFFFF))


def nrrd_file(fields, body):
    """An attached-data NRRD: magic, ``field: value`` lines, a blank line, body."""
    head = "NRRD0004\n" + "".join(f"{k}: {v}\n" for k, v in fields.items()) + "\n"
    return head.encode("ascii") + body


def tiff_file(width, length, *, compression=1, strip=b"\0" * 16, bits=8):
    """A one-page, one-strip baseline TIFF (little-endian) whose header says
    ``width`` x ``length`` whatever ``strip`` holds."""
    entries = [(256, 4, width), (257, 4, length), (258, 3, bits), (259, 3, compression),
               (262, 3, 1), (273, 4, None), (277, 3, 1), (278, 4, length), (279, 4, len(strip))]
    data_at = 8 + 2 + 12 * len(entries) + 4
    out = b"II*\0" + struct.pack("<IH", 8, len(entries))
    for tag, kind, value in entries:
        value = data_at if value is None else value
        out += struct.pack("<HHI", tag, kind, 1)
        out += struct.pack("<HH", value, 0) if kind == 3 else struct.pack("<I", value)
    return out + b"\0\0\0\0" + strip


def vox_file(models, nodes=b""):
    """A MagicaVoxel file: ``models`` is a list of (size, xyz uint8 (K, 3))."""
    def chunk(cid, content=b"", children=b""):
        return cid + struct.pack("<ii", len(content), len(children)) + content + children
    body = b""
    for size, xyz in models:
        xyzi = np.empty((len(xyz), 4), np.uint8)
        xyzi[:, :3] = xyz
        xyzi[:, 3] = 1
        body += chunk(b"SIZE", struct.pack("<iii", *size))
        body += chunk(b"XYZI", struct.pack("<i", len(xyz)) + xyzi.tobytes())
    return b"VOX " + struct.pack("<i", 150) + chunk(b"MAIN", b"", body + nodes)


def vox_instances(model, copies):
    """Scene graph nodes: root transform 0 -> group 1 -> ``copies`` transforms,
    each to a shape node of ``model``, all at the same translation."""
    def chunk(cid, content):
        return cid + struct.pack("<ii", len(content), 0) + content
    empty = struct.pack("<i", 0)
    out = chunk(b"nTRN", struct.pack("<i", 0) + empty + struct.pack("<iiii", 1, -1, -1, 0))
    kids = [2 + 2 * i for i in range(copies)]
    out += chunk(b"nGRP", struct.pack("<i", 1) + empty + struct.pack(f"<i{copies}i", copies, *kids))
    for i in range(copies):
        out += chunk(b"nTRN", struct.pack("<i", 2 + 2 * i) + empty
                     + struct.pack("<iiii", 3 + 2 * i, -1, 0, 0))
        out += chunk(b"nSHP", struct.pack("<i", 3 + 2 * i) + empty + struct.pack("<ii", 1, model)
                     + empty)
    return out
