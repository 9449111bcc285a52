"""The FMU state as bytes, as data: the format CONEFMU-STATE-2 (issue 16, Build 4).

fmi2SerializeFMUstate hands these bytes to the host, which may write them to disk and give
them back later, or to someone else: restoring them must never run code. So the format holds
only numbers, strings and arrays of numbers, and the reader (`loads`) builds nothing but
dicts, lists, tuples, numpy arrays and scalars, floats, ints, bools, strings and None -- no
pickle, no class looked up by name, no eval. The objects of a model (solver steps, factorised
matrices, ...) are turned into such plain data by the model itself (model.Solver's
get_state_data / set_state_data), which also checks what it is given back.

Layout (all integers little-endian)::

    offset  size  content
    0       16    magic b"CONEFMU-STATE-2\\n"
    16      8     H: length of the header (uint64)
    24      8     P: length of the payload (uint64)
    32      32    SHA-256 of header + payload
    64      H     header: UTF-8 JSON object {"format": 2, "meta": {...}, "tree": node,
                  "arrays": [[dtype, shape, order], ...]}
    64 + H  P     payload: the arrays' bytes back to back, each padded to a multiple of 8

The total length must be exactly 64 + H + P. `meta` is a JSON object of plain values (who
wrote the state: FMU class, FMI phase, a fingerprint of the variables); `tree` encodes the
state itself, node by node:

    null, true, false, a string, an integer  ->  None, bool, str, int
    a JSON number with "." or an exponent    ->  float (finite)
    {"$f": "nan" | "inf" | "-inf"}           ->  a float that is not finite
    {"$c": [re, im]}                         ->  complex (re, im: float nodes)
    [node, ...]                              ->  list
    {"$t": [node, ...]}                      ->  tuple
    {"$d": {"key": node, ...}}               ->  dict with string keys
    {"$a": i}                                ->  numpy array number i of "arrays"
    {"$s": i}                                ->  numpy scalar: 0-d array number i, as arr[()]

Arrays: dtype one of ARRAY_DTYPES ("<f8", "<c16", "<i4", "<i8", "|u1", "|b1"), shape a
list of at most 8 sizes, order "C" or "F" (Fortran order is kept for LAPACK's factors, as
pickle keeps it). Each array is copied out of the payload (the result owns its memory).

Anything else -- an unknown magic, another format number, a wrong length, a checksum that
does not match, JSON that is not this encoding, an unknown dtype, sizes that do not add up,
a header or payload beyond the limits -- raises StateError with the reason. The checksum
detects truncation and accidental damage; it is not a signature (whoever can write a state
can compute it), and it need not be one: the reader is safe on any input. What the data
means is checked by whoever restores it (FmiSlave, the slave, the model).

The previous format, CONEFMU-STATE-1, was a pickle: `loads` refuses it (StateError saying
so) without looking past the magic.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from typing import Any, Tuple

import numpy as np

__all__ = ["MAGIC", "OLD_MAGIC", "FORMAT", "StateError", "dumps", "loads", "ARRAY_DTYPES"]

MAGIC = b"CONEFMU-STATE-2\n"
OLD_MAGIC = b"CONEFMU-STATE-1\n"
FORMAT = 2
_PREFIX = struct.Struct("<16sQQ32s")          # magic, H, P, sha256
ARRAY_DTYPES = {k: np.dtype(k) for k in ("<f8", "<c16", "<i4", "<i8", "|u1", "|b1")}
_BY_KIND = {(d.kind, d.itemsize): k for k, d in ARRAY_DTYPES.items()}
MAX_HEADER = 16 << 20          # bytes
MAX_PAYLOAD = 1 << 30
MAX_NDIM = 8
MAX_DEPTH = 32


class StateError(ValueError):
    """The bytes are not a valid state of this format."""


# ------------------------------------------------------------------------------ writing
def _dtype_key(arr: np.ndarray) -> str:
    key = _BY_KIND.get((arr.dtype.kind, arr.dtype.itemsize))
    if key is None or arr.dtype.fields is not None:
        raise TypeError(f"arrays of dtype {arr.dtype} cannot be saved in an FMU state")
    return key


class _Writer:
    def __init__(self):
        self.arrays = []      # [dtype, shape, order]
        self.chunks = []
        self.size = 0

    def array(self, arr: np.ndarray) -> int:
        key = _dtype_key(arr)
        order = "F" if (arr.ndim > 1 and arr.flags.f_contiguous and
                        not arr.flags.c_contiguous) else "C"
        data = np.asarray(arr, dtype=ARRAY_DTYPES[key]).tobytes(order=order)
        if arr.ndim > MAX_NDIM:
            raise TypeError(f"arrays of more than {MAX_NDIM} dimensions cannot be saved")
        self.arrays.append([key, list(arr.shape), order])
        pad = -len(data) % 8
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        return len(self.arrays) - 1

    def node(self, x, depth=0):
        if depth > MAX_DEPTH:
            raise TypeError("the state is nested too deeply")
        if x is None or isinstance(x, (bool, str)):
            return x
        if isinstance(x, int) and not isinstance(x, np.integer):
            return x
        if isinstance(x, float) and type(x) is float:
            return x if math.isfinite(x) else {"$f": repr(x)}
        if isinstance(x, complex) and type(x) is complex:
            return {"$c": [self.node(x.real), self.node(x.imag)]}
        if isinstance(x, np.ndarray):
            return {"$a": self.array(x)}
        if isinstance(x, np.generic):
            return {"$s": self.array(np.asarray(x))}
        if isinstance(x, list):
            return [self.node(v, depth + 1) for v in x]
        if isinstance(x, tuple):
            return {"$t": [self.node(v, depth + 1) for v in x]}
        if isinstance(x, dict):
            out = {}
            for k, v in x.items():
                if not isinstance(k, str):
                    raise TypeError(f"dict keys in an FMU state must be strings, got {k!r}")
                out[k] = self.node(v, depth + 1)
            return {"$d": out}
        raise TypeError(f"a {type(x).__name__} cannot be saved in an FMU state (plain data "
                        "only: dicts, lists, tuples, numpy arrays, numbers, strings, None)")


def dumps(meta: dict, tree: Any) -> bytes:
    """The bytes of a state: `meta` (JSON-able plain values) and `tree` (plain data)."""
    writer = _Writer()
    encoded = writer.node(tree)
    header = json.dumps({"format": FORMAT, "meta": meta, "tree": encoded,
                         "arrays": writer.arrays}, allow_nan=False,
                        separators=(",", ":")).encode("utf-8")
    payload = b"".join(writer.chunks)
    digest = hashlib.sha256(header + payload).digest()
    return _PREFIX.pack(MAGIC, len(header), len(payload), digest) + header + payload


# ------------------------------------------------------------------------------ reading
def _reject_constant(name):
    raise StateError(f"header holds the non-standard JSON constant {name}")


def loads(data) -> Tuple[dict, Any]:
    """(meta, tree) from the bytes of a state; StateError if they are anything else."""
    try:
        data = bytes(data)
    except Exception:
        raise StateError("not bytes") from None
    if data.startswith(OLD_MAGIC):
        raise StateError("this state has the old format CONEFMU-STATE-1, a Python pickle, "
                         "which is no longer read because restoring it could run code; "
                         "save the state again with this version of the FMU")
    if len(data) < _PREFIX.size:
        raise StateError(f"{len(data)} bytes: too short for a state (truncated?)")
    magic, n_header, n_payload, digest = _PREFIX.unpack_from(data)
    if magic != MAGIC:
        raise StateError("unknown magic (not a state of this format)")
    if n_header > MAX_HEADER or n_payload > MAX_PAYLOAD:
        raise StateError("header or payload larger than the limits of the format")
    if len(data) != _PREFIX.size + n_header + n_payload:
        raise StateError(f"length {len(data)} does not match the {_PREFIX.size} + "
                         f"{n_header} + {n_payload} bytes the state announces (truncated?)")
    body = memoryview(data)[_PREFIX.size:]
    if hashlib.sha256(body).digest() != digest:
        raise StateError("checksum mismatch (damaged or altered)")
    try:
        header = json.loads(bytes(body[:n_header]).decode("utf-8"),
                            parse_constant=_reject_constant)
    except StateError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise StateError(f"header is not valid JSON: {exc}") from None
    if not isinstance(header, dict) or set(header) != {"format", "meta", "tree", "arrays"}:
        raise StateError("header does not have the fields format, meta, tree, arrays")
    if header["format"] != FORMAT or type(header["format"]) is not int:
        raise StateError(f"format {header['format']!r} is not {FORMAT}")
    if not isinstance(header["meta"], dict):
        raise StateError("meta is not an object")
    arrays = _read_arrays(header["arrays"], body[n_header:])
    tree = _Reader(arrays).node(header["tree"], 0)
    return header["meta"], tree


def _read_arrays(table, payload: memoryview) -> list:
    if not isinstance(table, list):
        raise StateError("arrays is not a list")
    out, offset = [], 0
    for i, entry in enumerate(table):
        if not (isinstance(entry, list) and len(entry) == 3):
            raise StateError(f"array {i}: entry is not [dtype, shape, order]")
        key, shape, order = entry
        dtype = ARRAY_DTYPES.get(key) if isinstance(key, str) else None
        if dtype is None:
            raise StateError(f"array {i}: dtype {key!r} is not one of {sorted(ARRAY_DTYPES)}")
        if not (isinstance(shape, list) and len(shape) <= MAX_NDIM
                and all(type(n) is int and 0 <= n for n in shape)):
            raise StateError(f"array {i}: shape {shape!r} is not a list of sizes")
        if order not in ("C", "F"):
            raise StateError(f"array {i}: order {order!r} is not C or F")
        count = math.prod(shape)
        nbytes = count * dtype.itemsize
        if offset + nbytes > len(payload):
            raise StateError(f"array {i}: {nbytes} bytes past the end of the payload")
        arr = np.frombuffer(payload, dtype=dtype, count=count, offset=offset)
        arr = arr.reshape(shape, order=order).copy(order="K")
        if dtype.kind == "b" and not np.isin(np.frombuffer(payload, np.uint8, count, offset),
                                             (0, 1)).all():
            raise StateError(f"array {i}: booleans other than 0 and 1")
        out.append(arr)
        offset += nbytes + (-nbytes % 8)
    if offset != len(payload):
        raise StateError(f"payload has {len(payload)} bytes, the arrays {offset}")
    return out


class _Reader:
    def __init__(self, arrays):
        self.arrays = arrays
        self.used = set()

    def array(self, i):
        if type(i) is not int or not 0 <= i < len(self.arrays):
            raise StateError(f"reference to array {i!r}, which does not exist")
        if i in self.used:
            raise StateError(f"array {i} referenced twice")
        self.used.add(i)
        return self.arrays[i]

    def node(self, x, depth):
        if depth > MAX_DEPTH:
            raise StateError("nested too deeply")
        if x is None or isinstance(x, (bool, str)):
            return x
        if type(x) is int:
            return x
        if type(x) is float:
            if not math.isfinite(x):
                raise StateError("a number out of the range of a double")
            return x
        if isinstance(x, list):
            return [self.node(v, depth + 1) for v in x]
        if isinstance(x, dict) and len(x) == 1:
            (tag, value), = x.items()
            if tag == "$d" and isinstance(value, dict):
                return {k: self.node(v, depth + 1) for k, v in value.items()}
            if tag == "$t" and isinstance(value, list):
                return tuple(self.node(v, depth + 1) for v in value)
            if tag == "$a":
                return self.array(value)
            if tag == "$s":
                arr = self.array(value)
                if arr.ndim != 0:
                    raise StateError("a numpy scalar must be a 0-d array")
                return arr[()]
            if tag == "$f" and value in ("nan", "inf", "-inf"):
                return float(value)
            if tag == "$c" and isinstance(value, list) and len(value) == 2:
                re, im = (self.node(v, depth + 1) for v in value)
                if not all(type(v) is float for v in (re, im)):
                    raise StateError("a complex number needs two floats")
                return complex(re, im)
        raise StateError(f"unknown node in the state tree: {str(x)[:80]}")
