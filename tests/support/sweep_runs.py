"""Row functions for tests/test_sweep.py that run in the sweep's worker processes (importable
there as support.sweep_runs: the workers get the test process's sys.path)."""

from __future__ import annotations

import os
import signal

from model.analysis.sweep import design_row

KILLER_V = 13.0           # the scene with this speed kills its worker


def row_or_die(scene):
    """design_row, except that the scene at V = KILLER_V kills its own worker process, as a
    segfault or the out-of-memory killer would."""
    if scene.V == KILLER_V:
        os.kill(os.getpid(), signal.SIGKILL)
    return design_row(scene)
