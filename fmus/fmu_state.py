"""The serialised FMU state: a data-only, versioned byte layout (fmi2SerializeFMUstate).

The bytes a host hands to fmi2DeSerializeFMUstate are untrusted input: they may come from a
file, another machine or another FMU. They are therefore never unpickled or evaluated; they
are parsed as plain data and checked against what this FMU expects before anything is
restored. Layout (all integers little-endian):

    offset  size  field
    0       8     magic b"TEDHRFMS"
    8       2     format version (:data:`VERSION`)
    10      2     length g of the model GUID
    12      2     length m of the model name
    14      2     reserved, 0
    16      4     length j of the JSON document
    20      4     number n of float64 values in the array block
    24      8     total size in bytes (must equal the size passed by the host)
    32      g     model GUID (UTF-8), as in modelDescription.xml
    ...     m     model name (the slave class, = modelIdentifier)
    ...     j     JSON document (UTF-8): the state tree
    ...     8 n   array block: float64 values, little-endian

The JSON tree holds only numbers, booleans, null, strings, lists and objects with string keys;
a numpy array is the object ``{"@a": [offset, shape]}``, its values ``prod(shape)`` float64s of
the array block from ``offset`` on. :func:`decode` checks the header (magic, version, sizes,
GUID, model) and :func:`conform` checks the tree against the FMU's own current state (same
keys, same kinds, same array widths), so a restore sees only data of the shapes it wrote.
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

import numpy as np

MAGIC = b"TEDHRFMS"
VERSION = 1
_HEADER = struct.Struct("<8sHHHHIIQ")
MAX_BYTES = 64 * 2**20
"""Largest serialised state accepted (a TedHR state is some 100 kB)."""
_ARRAY = "@a"


class StateFormatError(ValueError):
    """Serialised FMU state bytes that are not a state of this FMU; the message says why."""


def encode(tree: Any, guid: str, model: str) -> bytes:
    """The bytes of a state tree (numbers, bools, None, str, lists/tuples, str-keyed dicts, arrays)."""
    blocks: list[np.ndarray] = []
    count = [0]

    def walk(x: Any) -> Any:
        if isinstance(x, np.ndarray):
            a = np.ascontiguousarray(x, dtype="<f8")
            ref = {_ARRAY: [count[0], list(a.shape)]}
            blocks.append(a.reshape(-1))
            count[0] += a.size
            return ref
        if isinstance(x, dict):
            return {str(k): walk(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [walk(v) for v in x]
        if isinstance(x, (np.floating, np.integer, np.bool_)):
            return x.item()
        if x is None or isinstance(x, (bool, int, float, str)):
            return x
        raise TypeError(f"FMU state holds a {type(x).__name__}, which the state format does not carry")

    doc = json.dumps(walk(tree), allow_nan=True, separators=(",", ":")).encode()
    g, m = guid.encode(), model.encode()
    arrays = np.concatenate(blocks).astype("<f8").tobytes() if blocks else b""
    total = _HEADER.size + len(g) + len(m) + len(doc) + len(arrays)
    head = _HEADER.pack(MAGIC, VERSION, len(g), len(m), 0, len(doc), count[0], total)
    return head + g + m + doc + arrays


def decode(data: bytes, guid: str | None, model: str | None) -> tuple[Any, str, str]:
    """(state tree, GUID, model) of ``data``; raises :class:`StateFormatError` naming what does not
    fit. ``guid`` / ``model`` None: not checked here (the caller checks them later)."""
    data = bytes(data)
    if len(data) < _HEADER.size:
        raise StateFormatError(f"{len(data)} bytes are too short for a TedHR FMU state (header {_HEADER.size} bytes)")
    magic, version, g, m, _, j, n, total = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise StateFormatError("not a TedHR FMU state (wrong magic bytes; pickled or foreign states are refused)")
    if version != VERSION:
        raise StateFormatError(f"state format version {version}; this FMU reads version {VERSION}")
    if total != len(data) or total > MAX_BYTES or _HEADER.size + g + m + j + 8 * n != total:
        raise StateFormatError(f"state size mismatch: {len(data)} bytes given, header says {total} "
                               f"(at most {MAX_BYTES})")
    pos = _HEADER.size
    got_guid = data[pos:pos + g].decode("utf-8", "replace")
    got_model = data[pos + g:pos + g + m].decode("utf-8", "replace")
    if model is not None and got_model != model:
        raise StateFormatError(f"this is a state of model {got_model!r}, not of {model!r}")
    if guid is not None and got_guid != guid:
        raise StateFormatError(f"state of FMU GUID {got_guid!r}; this FMU is {guid!r} (another build)")
    pos += g + m
    try:
        tree = json.loads(data[pos:pos + j].decode("utf-8"))
    except (ValueError, RecursionError) as e:
        raise StateFormatError(f"state document unreadable: {e}") from None
    values = np.frombuffer(data, dtype="<f8", count=n, offset=pos + j) if n else np.empty(0)

    def walk(x: Any) -> Any:
        if isinstance(x, dict):
            if set(x) == {_ARRAY}:
                ref = x[_ARRAY]
                ok = (isinstance(ref, list) and len(ref) == 2 and isinstance(ref[0], int)
                      and isinstance(ref[1], list) and all(isinstance(s, int) and s >= 0 for s in ref[1]))
                size = math.prod(ref[1]) if ok else -1
                if not ok or not 0 <= ref[0] <= ref[0] + size <= n:
                    raise StateFormatError(f"bad array reference {ref!r} in the state")
                return values[ref[0]:ref[0] + size].astype(float).reshape(ref[1])
            return {k: walk(v) for k, v in x.items()}
        if isinstance(x, list):
            return [walk(v) for v in x]
        return x

    return walk(tree), got_guid, got_model


def _kind(x: Any) -> str:
    if isinstance(x, np.ndarray):
        return "array"
    if isinstance(x, bool):
        return "bool"
    if x is None or isinstance(x, (int, float)):
        return "number"
    if isinstance(x, str):
        return "str"
    if isinstance(x, dict):
        return "dict"
    if isinstance(x, (list, tuple)):
        return "list"
    return type(x).__name__


def conform(template: Any, value: Any, path: str = "state", free_length: tuple[str, ...] = ()) -> None:
    """Raise :class:`StateFormatError` unless ``value`` has the structure of ``template``.

    Dicts: the same keys; lists: the same length (except at paths in ``free_length``, lists of
    strings); arrays: the same number of dimensions and the same sizes except the first (noise
    blocks are refilled in chunks); numbers: an int where the template holds an int, any number or
    null where it holds a float or null (a time not yet sampled)."""
    kt, kv = _kind(template), _kind(value)
    if kt != kv:
        raise StateFormatError(f"{path}: a {kv} where the FMU keeps a {kt}")
    if kt == "dict":
        if set(template) != set(value):
            diff = sorted(set(template) ^ set(value))
            raise StateFormatError(f"{path}: keys differ from this FMU's ({', '.join(map(str, diff[:5]))})")
        for k in template:
            conform(template[k], value[k], f"{path}.{k}", free_length)
    elif kt == "list":
        if path in free_length:
            if not all(isinstance(v, str) for v in value) or len(value) > 64:
                raise StateFormatError(f"{path}: expected at most 64 strings")
            return
        if len(template) != len(value):
            raise StateFormatError(f"{path}: {len(value)} entries where the FMU keeps {len(template)}")
        for i, (a, b) in enumerate(zip(template, value)):
            conform(a, b, f"{path}[{i}]", free_length)
    elif kt == "array":
        if template.ndim != value.ndim or template.shape[1:] != value.shape[1:] or (
                template.ndim == 1 and template.shape != value.shape):
            raise StateFormatError(f"{path}: array of shape {value.shape} where the FMU keeps {template.shape}")
        # an FMU never keeps NaN or inf in its state (its inputs and steps refuse them), so a state that
        # holds one was made elsewhere: refused here rather than failing the next doStep
        if value.dtype.kind in "fc" and not np.isfinite(value).all():
            raise StateFormatError(f"{path}: holds NaN or inf, which an FMU state never does")
    elif kt == "number" and isinstance(template, int) and not isinstance(value, int):
        raise StateFormatError(f"{path}: {value!r} where the FMU keeps an integer")
    elif kt == "number" and isinstance(value, float) and not math.isfinite(value):
        raise StateFormatError(f"{path}: {value!r}, which an FMU state never holds")
