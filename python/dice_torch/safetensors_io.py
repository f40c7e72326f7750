"""Safetensors read/write with the C++ reader's rules (core/io/safetensors.cpp).

The writer produces the same bytes as `dice::serialize_safetensors`: a compact JSON header with
keys sorted (tensors, their fields and the metadata), padded with spaces to 8 bytes, then the
F32 data of the tensors in name order. So a file read and written again is byte-identical.
"""
import hashlib
import json
import struct
import sys

import numpy as np

from . import files

MAX_HEADER_BYTES = 100_000_000
MAX_FILE_BYTES = files.MAX_SAFETENSORS_BYTES
# The metadata key of the content hash dice writes into every file (docs/limits.md): SHA-256
# over the other metadata, the tensor table and the data. Verified on read, then removed from
# the metadata; the writer adds it again, so a file read and written is still byte-identical.
CONTENT_HASH_KEY = "dice_sha256"


def content_hash(metadata, table, data) -> str:
    """The C++ `content_hash`: each string NUL-terminated, metadata in key order (without the
    hash itself), the table (name, dtype, shape) in name order, then the data buffer."""
    h = hashlib.sha256()

    def add(text):
        h.update(text.encode("utf-8") + b"\0")

    add("dice-content-hash-v1")
    for key in sorted(metadata, key=lambda k: k.encode("utf-8")):
        if key == CONTENT_HASH_KEY:
            continue
        add(key)
        add(metadata[key])
    add("tensors")
    for name, dtype, shape in sorted(table, key=lambda e: e[0].encode("utf-8")):
        add(name)
        add(dtype)
        add("".join(f"{d}," for d in shape))
    add("data")
    h.update(data)
    return h.hexdigest()
_DTYPES = {"F32": (np.dtype("<f4"), 4), "F16": (np.dtype("<f2"), 2), "BF16": (None, 2)}
_FLOATS_TEXT = "F32, F16 or BF16"


class SafetensorsError(ValueError):
    """A file the strict reader refuses; the message starts with the file name."""


def parse_layout(data, source: str, dtypes=None, dtypes_text=None):
    """The checks of the file's layout, before any tensor value is read: the header length,
    the header's JSON, the metadata strings, each tensor entry (dtype among `dtypes`, a dict
    {name: (numpy dtype or None, bytes per value)}, default F32/F16/BF16; shape; offsets;
    byte size) and that the tensors cover the data buffer exactly. Returns (metadata: {str:
    str} with the content hash key still in it, entries: [(name, dtype, shape, begin, end)] in
    header order, buffer: memoryview of the data buffer). The content hash is not checked."""
    if dtypes is None:
        dtypes, dtypes_text = _DTYPES, _FLOATS_TEXT

    def fail(what):
        raise SafetensorsError(f"{source}: {what}")

    if len(data) < 8:
        fail(f"file is {len(data)} bytes, shorter than the 8-byte safetensors header length")
    (header_bytes,) = struct.unpack("<Q", data[:8])
    if header_bytes > MAX_HEADER_BYTES:
        fail(f"header length {header_bytes} is absurdly large (limit {MAX_HEADER_BYTES})")
    if header_bytes > len(data) - 8:
        fail(f"header length {header_bytes} is past the end of the file "
             f"({len(data) - 8} bytes follow the length)")
    repeated = {}

    def keep_repeats(pairs):
        obj = {}
        for key, value in pairs:
            if key in obj:
                repeated.setdefault(id(obj), key)
            obj[key] = value
        return obj

    try:
        header = json.loads(data[8:8 + header_bytes].decode("utf-8"), object_pairs_hook=keep_repeats)
    except (ValueError, UnicodeDecodeError) as e:
        fail(f"header is not valid JSON ({str(e).splitlines()[0]})")
    except RecursionError:
        fail("header is not valid JSON (nested too deeply)")
    # As the C++ reader: only a repeated top-level name (it would silently drop a tensor).
    if isinstance(header, dict) and id(header) in repeated:
        fail(f"header names '{repeated[id(header)]}' twice")
    if not isinstance(header, dict):
        fail("header must be a JSON object")
    buffer = memoryview(data)[8 + header_bytes:]
    metadata, entries = {}, []
    for name, value in header.items():
        if name == "__metadata__":
            if not isinstance(value, dict):
                fail('"__metadata__" must be an object of strings')
            for key, text in value.items():
                if not isinstance(text, str):
                    fail(f'"__metadata__" value of "{key}" must be a string')
                metadata[key] = text
            continue
        entries.append(_entry(name, value, len(buffer), fail, dtypes, dtypes_text))
    covered = 0
    for name, _, _, begin, end in sorted(entries, key=lambda e: (e[3], e[4])):
        if begin != covered:
            kind = "overlap" if begin < covered else "hole"
            fail(f"tensor '{name}': data starts at byte {begin} but the previous tensor ends at "
                 f"byte {covered} ({kind}); tensors must cover the data buffer exactly")
        covered = end
    if covered != len(buffer):
        fail(f"tensors cover {covered} of {len(buffer)} data bytes; tensors must cover the data "
             "buffer exactly (trailing bytes)")
    return metadata, entries, buffer


def parse(data: bytes, source: str):
    """Returns (tensors: {name: float32 ndarray}, metadata: {str: str})."""
    def fail(what):
        raise SafetensorsError(f"{source}: {what}")

    metadata, entries, buffer = parse_layout(data, source)
    stored = metadata.pop(CONTENT_HASH_KEY, None)
    if stored is not None:
        actual = content_hash(metadata, [(e[0], e[1], e[2]) for e in entries], bytes(buffer))
        if stored != actual:
            fail(f"content hash mismatch ({CONTENT_HASH_KEY} {stored[:16]}…, contents hash to "
                 f"{actual[:16]}…): the file changed after dice wrote it (a bit flip, a truncated "
                 "copy or an edit); restore it, or re-run the command that wrote it")
    elif source not in _noted:
        _noted.add(source)
        print(f"note: {source}: has no content hash (written before dice recorded one, or by "
              "another tool); loaded unverified", file=sys.stderr)
    tensors = {}
    for name, dtype, shape, begin, end in entries:
        raw = bytes(buffer[begin:end])
        if dtype == "BF16":
            bits = np.frombuffer(raw, dtype="<u2").astype(np.uint32) << 16
            values = bits.view(np.float32)
        else:
            values = np.frombuffer(raw, dtype=_DTYPES[dtype][0]).astype(np.float32)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            what = "NaN" if np.isnan(values[bad[0]]) else "infinite"
            fail(f"tensor '{name}': {what} value at flat index {bad[0]}")
        tensors[name] = values.reshape(shape).copy()
    return tensors, metadata


_noted = set()


def _entry(name, value, buffer_bytes, fail, dtypes=_DTYPES, dtypes_text=_FLOATS_TEXT):
    def bad(what):
        fail(f"tensor '{name}': {what}")

    if not isinstance(value, dict):
        bad("entry must be an object")
    for key in ("dtype", "shape", "data_offsets"):
        if key not in value:
            bad(f'missing field "{key}"')
    dtype = value["dtype"]
    if not isinstance(dtype, str):
        bad('"dtype" must be a string')
    if dtype not in dtypes:
        bad(f'dtype "{dtype}" is not supported (expected {dtypes_text})')
    shape = value["shape"]
    if not isinstance(shape, list):
        bad('"shape" must be an array of integers')
    for i, d in enumerate(shape):
        if not isinstance(d, int) or isinstance(d, bool):
            bad(f'"shape"[{i}] must be an integer')
        if d < 0:
            bad(f'"shape"[{i}] is negative ({d})')
    offsets = value["data_offsets"]
    if not isinstance(offsets, list) or len(offsets) != 2:
        bad('"data_offsets" must be an array [begin, end]')
    if not all(isinstance(o, int) and not isinstance(o, bool) for o in offsets):
        bad('"data_offsets" must hold two integers')
    begin, end = offsets
    if begin < 0 or end < 0:
        bad('"data_offsets" must not be negative')
    if begin > end:
        bad(f'"data_offsets" begin {begin} is after end {end}')
    if end > buffer_bytes:
        bad(f'"data_offsets" end {end} is past the data buffer ({buffer_bytes} bytes)')
    numel = 1
    for d in shape:
        numel *= d
    expected = numel * dtypes[dtype][1]
    if end - begin != expected:
        bad(f"byte size {end - begin} does not match shape ({numel} values x "
            f"{dtypes[dtype][1]} bytes = {expected})")
    return name, dtype, shape, begin, end


def read(path):
    """parse() of the regular file PATH (at most MAX_FILE_BYTES, docs/limits.md)."""
    try:
        data = files.read_regular(path, MAX_FILE_BYTES)
    except files.FileError as e:
        raise SafetensorsError(str(e)) from None
    return parse(data, path)


def serialize(tensors, metadata=None) -> bytes:
    metadata = dict(metadata or {})
    if CONTENT_HASH_KEY in metadata:
        raise SafetensorsError(f'serialize safetensors: metadata key "{CONTENT_HASH_KEY}" is '
                               "reserved for the content hash the writer adds")
    header = {}
    offset = 0
    blobs = []
    table = []
    for name in sorted(tensors, key=lambda s: s.encode("utf-8")):
        if name == "__metadata__":
            raise SafetensorsError(f"serialize safetensors: tensor '{name}': the name is reserved "
                                   "for metadata")
        array = np.ascontiguousarray(np.asarray(tensors[name], dtype="<f4"))
        bad = np.flatnonzero(~np.isfinite(array.reshape(-1)))
        if bad.size:
            raise SafetensorsError(f"serialize safetensors: tensor '{name}': non-finite value at "
                                   f"flat index {bad[0]}")
        blob = array.tobytes()
        header[name] = {"data_offsets": [offset, offset + len(blob)], "dtype": "F32",
                        "shape": list(array.shape)}
        table.append((name, "F32", list(array.shape)))
        offset += len(blob)
        blobs.append(blob)
    data = b"".join(blobs)
    metadata[CONTENT_HASH_KEY] = content_hash(metadata, table, data)
    header["__metadata__"] = {k: metadata[k] for k in sorted(metadata)}
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    text = text.encode("utf-8")
    text += b" " * ((8 - len(text) % 8) % 8)
    return struct.pack("<Q", len(text)) + text + data


def write_atomic(path, data: bytes):
    """files.write_atomic: temp file in the target's folder, fsync, rename (a reader never sees
    half a file); character devices and FIFOs written through; other kinds refused."""
    files.write_atomic(path, data)


def write(path, tensors, metadata=None):
    write_atomic(path, serialize(tensors, metadata))
