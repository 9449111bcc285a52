"""bench/mutants.py (issue 15, item 3) kept from rotting: every mutant's edit still applies to
exactly one place of the tree (a refactor that moves a mutated line must update the list,
not silently drop the mutant), and the quick mode runs one mutant end to end in a copy of
the tree (case 1, two reference tests) and sees it killed. The full run is a bench
(docs/validation.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import mutants  # noqa: E402

ISSUE_15 = ("(3.37) denominator: Q'.b x 1.05", "(3.37) numerator: Q.b' x 1.05",
            "(3.37) denominator: pi/4 x 1.01", "C'(t*) without M (erratum 2 reverted)",
            "(3.35) forcing term x 1.05", "force x 1.01", "membrane stiffness delta T x 1.01")


def test_every_mutant_applies_to_exactly_one_place():
    names = [m.name for m in mutants.MUTANTS]
    assert len(set(names)) == len(names)
    assert set(ISSUE_15) <= set(names)
    for m in mutants.MUTANTS:
        mutants.check_applies(m)
        assert m.old != m.new and m.kernel in ("c", "numpy"), m.name
        # a C mutant runs the compiled kernel; a Python one with a C twin runs without it
        assert m.kernel == "c" or not m.file.endswith(".c"), m.name
    motion = [m for m in mutants.MUTANTS if m.tests in (mutants.MOTION, mutants.MOTION_KERNEL)]
    assert len(motion) == 23                       # docs/physics.md, M.16


def test_independent_classification_names_existing_tests():
    for path, funcs in mutants.INDEPENDENT.items():
        text = (ROOT / path).read_text()
        for f in funcs or ():
            assert f"def {f}(" in text, (path, f)


def test_list_and_quick_run():
    listed = subprocess.run([sys.executable, str(ROOT / "bench" / "mutants.py"), "--list"],
                            capture_output=True, text=True, timeout=60)
    assert listed.returncode == 0 and len(listed.stdout.splitlines()) == len(mutants.MUTANTS)
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "mutants.py"), "--quick"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith("SUMMARY ")
    summary = json.loads(last[len("SUMMARY "):])
    assert summary["mutants"] == 1 and summary["killed"] == 1 and summary["goal_met"], summary
