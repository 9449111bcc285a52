"""bench/work_precision.py --quick makes every chart, the omissions list and the SUMMARY line
(issue 5). The full mode (no --quick) is for docs/; this runs the quick one into a temporary
folder so docs/ is never overwritten."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ("wp_case2_N20.png", "wp_case2_N60.png", "wp_case1_N20.png", "cost_growth.png",
           "stability_step.png", "breakdown_map.png", "regime_map.png", "daf.png",
           "fidelity.png")
KEYS = ("n20_vs_paper_rk4", "n20_vs_best_solve_ivp", "n60_vs_best_explicit",
        "plan_within_tol_fraction")


@pytest.mark.slow
def test_quick_mode_writes_charts_report_and_summary(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "work_precision.py"), "--quick",
                           "--out", str(tmp_path)], capture_output=True, text=True, env=env,
                          timeout=900, cwd=tmp_path)
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert lines[-1].startswith("SUMMARY "), lines[-5:]
    summary = json.loads(lines[-1][len("SUMMARY "):])
    for key in KEYS:
        assert key in summary
    for key in KEYS[:3]:
        assert summary[key] is None or summary[key] > 0
    assert 0.0 <= summary["plan_within_tol_fraction"] <= 1.0
    assert summary["mode"] == "quick"
    for name in FIGURES:
        f = tmp_path / "figures" / name
        assert f.is_file() and f.stat().st_size > 10_000, name
    report = (tmp_path / "performance.md").read_text()
    assert "## Omissions" in report and "## Work-precision" in report
    assert any(line.startswith("OMISSIONS (") for line in lines)
    n_omitted = summary["omissions"]
    assert (n_omitted == 0) == ("None: every run finished." in report)
    if n_omitted:                                # each omission is a row of the table
        section = report.split("## Omissions", 1)[1]
        assert section.count("\n| ") - 1 == n_omitted
    assert not (ROOT / "docs" / "figures" / "nonexistent").exists()
    print(f"work_precision --quick: {wall:.0f} s wall, summary {summary}")
