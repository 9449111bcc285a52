"""ruff over the project: catches a test defined twice (it never runs), an `assert x, y` that
always passes, unused imports and names; the rule set is in pyproject.toml."""

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_clean():
    ruff = shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (it is in the 'test' extra)")
    proc = subprocess.run([ruff, "check", "--output-format", "concise", "model", "conefmu",
                           "tests", "bench", "build_fmu.py"], cwd=ROOT, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
