"""The FMU state as bytes: what fmi2GetFMUstate hands to the C++ side and fmi2SerializeFMUstate
writes out. The payload is the slave's class, its FMI state and its full state."""

from __future__ import annotations

import pickle

__all__ = ["MAGIC", "encode", "decode"]

MAGIC = b"CONEFMU-STATE-1\n"


def encode(payload: dict) -> bytes:
    return MAGIC + pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)


def decode(data) -> dict:
    """The payload of `encode`; ValueError for anything else."""
    if not isinstance(data, bytes) or not data.startswith(MAGIC):
        raise ValueError("not an FMU state of this FMU (bad or truncated data)")
    return pickle.loads(data[len(MAGIC):])
