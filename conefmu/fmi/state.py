"""The FMU state as bytes, as data: the format CONEFMU-STATE-2 (issue 16, Build 4).

fmi2SerializeFMUstate hands these bytes to the host, which may write them to disk and give
them back later, or to someone else: restoring them must never run code. So the format holds
only numbers, strings and arrays of numbers, and the reader (`loads`) builds nothing but
dicts, lists, tuples, numpy arrays and scalars, floats, ints, bools, strings and None -- no
pickle, no class looked up by name, no eval. The objects of a model (solver steps, factorised
matrices, ...) are turned into such plain data by the model itself (model.Solver's
get_state_data / set_state_data), which also checks what it is given back. A state the
host only holds (fmi2GetFMUstate, then fmi2SetFMUstate, no serialisation) stays in memory
as a `SavedState` and is restored through `copy_tree`, the format's round trip without the
bytes.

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
list of at most 8 sizes (whose product, a zero counted as one, times the item size is at most
MAX_PAYLOAD), order "C" or "F" (Fortran order is kept for LAPACK's factors, as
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

__all__ = ["MAGIC", "OLD_MAGIC", "FORMAT", "StateError", "dumps", "loads", "copy_tree",
           "SavedState", "ARRAY_DTYPES"]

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


class _Walk:
    """What the format holds, walked once: `node` accepts exactly the plain data of the
    format and raises TypeError for anything else; the subclasses say what each kind of
    node becomes (_Writer: the JSON tree and the payload; _Copier: a copy of the data as
    `loads` would give it back)."""

    def node(self, x, depth=0):
        if depth > MAX_DEPTH:
            raise TypeError("the state is nested too deeply")
        kind = type(x)                 # the exact types first: most nodes are plain floats
        if kind is float:
            return x if math.isfinite(x) else self.special(x)
        if kind is str or kind is int or kind is bool or x is None:
            return x
        if kind is np.ndarray:
            return self.array(x)
        if kind is dict:
            return self.make_dict({k if type(k) is str else self.key(k): self.node(v, depth + 1)
                                   for k, v in x.items()})
        if kind is list:
            return [self.node(v, depth + 1) for v in x]
        if kind is tuple:
            return self.make_tuple([self.node(v, depth + 1) for v in x])
        return self.other(x, depth)

    def other(self, x, depth):
        """Subclasses of the plain types, numpy scalars, complex numbers."""
        if isinstance(x, str):
            return self.text(x)
        if isinstance(x, int) and not isinstance(x, np.integer):
            return int(x)
        if isinstance(x, complex) and type(x) is complex:
            return self.make_complex(self.node(x.real), self.node(x.imag))
        if isinstance(x, np.ndarray):
            return self.array(x)
        if isinstance(x, np.generic):
            return self.scalar(x)
        if isinstance(x, (list, tuple, dict)):
            return self.node(list(x) if isinstance(x, list) else tuple(x) if
                             isinstance(x, tuple) else dict(x), depth)
        raise TypeError(f"a {type(x).__name__} cannot be saved in an FMU state (plain data "
                        "only: dicts, lists, tuples, numpy arrays, numbers, strings, None)")

    def key(self, k):
        if not isinstance(k, str):
            raise TypeError(f"dict keys in an FMU state must be strings, got {k!r}")
        return self.text(k)

    @staticmethod
    def _layout(arr: np.ndarray):
        """dtype key and order the array is written in (Fortran order kept for LAPACK's
        factors, as pickle keeps it)."""
        key = _dtype_key(arr)
        if arr.ndim > MAX_NDIM:
            raise TypeError(f"arrays of more than {MAX_NDIM} dimensions cannot be saved")
        order = "F" if (arr.ndim > 1 and arr.flags.f_contiguous and
                        not arr.flags.c_contiguous) else "C"
        return key, order


class _Writer(_Walk):
    def __init__(self):
        self.arrays = []      # [dtype, shape, order]
        self.chunks = []
        self.size = 0

    def array(self, arr: np.ndarray):
        key, order = self._layout(arr)
        data = np.asarray(arr, dtype=ARRAY_DTYPES[key]).tobytes(order=order)
        self.arrays.append([key, list(arr.shape), order])
        pad = -len(data) % 8
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        return {"$a": len(self.arrays) - 1}

    def scalar(self, x):
        return {"$s": self.array(np.asarray(x))["$a"]}

    text = staticmethod(lambda x: x)

    def special(self, x):
        return {"$f": repr(x)}

    def make_complex(self, re, im):
        return {"$c": [re, im]}

    def make_tuple(self, items):
        return {"$t": items}

    def make_dict(self, items):
        return {"$d": items}


class _Copier(_Walk):
    def array(self, arr: np.ndarray):
        key, order = self._layout(arr)
        return np.array(arr, dtype=ARRAY_DTYPES[key], order=order)

    def scalar(self, x):
        return np.asarray(x, dtype=ARRAY_DTYPES[self._layout(np.asarray(x))[0]])[()]

    text = staticmethod(str.__str__)      # a str subclass as the str JSON would give back
    special = staticmethod(float)
    make_complex = staticmethod(complex)
    make_tuple = staticmethod(tuple)
    make_dict = staticmethod(lambda items: items)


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


def copy_tree(tree: Any) -> Any:
    """``loads(dumps(meta, tree))[1]`` without the bytes: a copy of the plain data, of the
    same types and values (arrays in the dtype and order the format keeps; numpy scalars,
    ints, floats, strings as `loads` builds them), TypeError for what `dumps` refuses. For
    the states an instance holds in memory (`SavedState`), restored again and again."""
    return _Copier().node(tree)


class SavedState:
    """An FMU state as fmi2GetFMUstate hands it to the host (an opaque pointer to it): the
    writer's meta and a private copy of its plain data, written to bytes only if the host
    serialises it (fmi2SerializedFMUstateSize and fmi2SerializeFMUstate each ask for the
    bytes; they are written once). A restore in the same process copies the data again and
    checks it as one from bytes, without encoding and decoding it."""

    __slots__ = ("meta", "tree", "_bytes")

    def __init__(self, meta: dict, tree: Any):
        self.meta, self.tree, self._bytes = dict(meta), copy_tree(tree), None

    def to_bytes(self) -> bytes:
        if self._bytes is None:
            self._bytes = dumps(self.meta, self.tree)
        return self._bytes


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
        # numpy sizes an array by its nonzero sizes: (0, 2**62) is empty, yet not an array
        # numpy can make ("array is too big"), so every shape must fit the payload's limit
        # (a shape without a zero does: its bytes must lie in the payload)
        if count == 0 and math.prod(max(n, 1) for n in shape) * dtype.itemsize > MAX_PAYLOAD:
            raise StateError(f"array {i}: shape {shape!r} beyond the format's limit of "
                             f"{MAX_PAYLOAD} bytes")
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
