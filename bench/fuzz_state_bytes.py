"""Coverage-guided fuzzing of the FMU state format's reader (conefmu/fmi/state.py `loads`).

    pip install atheris              # a fuzzing tool, not a dependency of conefmu
    python bench/fuzz_state_bytes.py [--seconds 600] [--corpus DIR]

libFuzzer (through atheris) mutates the header and payload of states of the format, with
their lengths and SHA-256 recomputed around each input (random bytes would all stop at the
checksum), guided by the branches it reaches in `loads`, `_read_arrays` and the tree
reader, and with a dictionary of the encoding's tokens ("$a", "$t", "<f8", ...). Anything
`loads` raises but StateError stops the run with the input that did it (a crash file).
The corpus starts from states written by `dumps` of trees with every kind of node.

2026-12-22: 16.9 million inputs in 601 s, nothing but StateError (coverage 90 edges, 216
features). bench/fuzz_state_data.py mutates what the data means instead.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOKENS = ['"$a"', '"$t"', '"$d"', '"$s"', '"$c"', '"$f"', '"nan"', '"-inf"', '"<f8"',
          '"<c16"', '"<i4"', '"<i8"', '"|u1"', '"|b1"', '"C"', '"F"', '"format"', '"meta"',
          '"tree"', '"arrays"', "true", "false", "null", "1e400", "-0.0", "99999999999", "[0,",
          '{"$a":0}']


def _format():
    """state.py alone (it needs numpy only), without importing the conefmu package."""
    spec = importlib.util.spec_from_file_location("_state_format",
                                                  ROOT / "conefmu" / "fmi" / "state.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _frame(fmt, body: bytes, k: int) -> bytes:
    header, payload = body[:k], body[k:]
    return fmt._PREFIX.pack(fmt.MAGIC, len(header), len(payload),
                            hashlib.sha256(header + payload).digest()) + header + payload


def _seeds(fmt, folder: Path) -> None:
    import numpy as np
    trees = [
        {"a": 1.0, "b": [1, 2, (3, "x")], "c": np.arange(6.0).reshape(2, 3), "d": None},
        {"z": np.zeros((2, 2), order="F"), "c": 1 + 2j, "n": float("nan"), "i": np.int32(3),
         "u": np.array([1, 2], np.uint8), "b": np.array([True, False]),
         "cc": np.ones(3, complex), "e": True},
        [np.float64(2.5), {"q": {"r": [np.empty(0), np.arange(3, dtype=np.int64)]}}],
    ]
    for i, tree in enumerate(trees):
        raw = fmt.dumps({"fmu": "ConeFMU"}, tree)
        n_header = int.from_bytes(raw[16:24], "little")
        (folder / f"seed{i}").write_bytes(n_header.to_bytes(2, "little") + raw[64:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=int, default=600)
    ap.add_argument("--corpus", help="corpus folder (default: a new temporary one)")
    args = ap.parse_args(argv)
    try:
        import atheris
    except ImportError:
        raise SystemExit("atheris is not installed: pip install atheris") from None
    fmt = _format()
    for name in ("loads", "_read_arrays"):
        setattr(fmt, name, atheris.instrument_func(getattr(fmt, name)))
    fmt._Reader.node = atheris.instrument_func(fmt._Reader.node)
    fmt._Reader.array = atheris.instrument_func(fmt._Reader.array)

    def one_input(data: bytes):
        if len(data) < 2:
            return
        k = int.from_bytes(data[:2], "little") % (len(data) - 1)   # header | payload
        try:
            fmt.loads(_frame(fmt, data[2:], k))
        except fmt.StateError:
            pass

    work = Path(tempfile.mkdtemp(prefix="state_bytes_fuzz_"))
    corpus = Path(args.corpus) if args.corpus else work / "corpus"
    corpus.mkdir(parents=True, exist_ok=True)
    _seeds(fmt, corpus)
    (work / "tokens.dict").write_text("".join(f'"{t.replace(chr(34), chr(92) + chr(34))}"\n'
                                              for t in TOKENS))
    atheris.Setup([sys.argv[0], f"-max_total_time={args.seconds}", "-max_len=4096",
                   f"-dict={work / 'tokens.dict'}", f"-artifact_prefix={work}/",
                   str(corpus)], one_input)
    atheris.Fuzz()
    return 0


if __name__ == "__main__":
    sys.exit(main())
