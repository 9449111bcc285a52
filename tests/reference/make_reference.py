"""Write the reference trajectories tests/reference/*.csv (run from the repository root):

    python tests/reference/make_reference.py            # compare a fresh run with the CSVs
    python tests/reference/make_reference.py --write    # regenerate them (a deliberate act)

Each case of CASES is run with `model.simulate` at the library defaults (shell model,
radau13, rtol 1e-9) on a fixed grid of times and written with 17 significant digits: t, the
stage, a, adot, F, w_max, b_1..b_N and, at the four gauges x/R = 0.25, 0.5, 0.75, 0.95 of
the FMU, w and the four tension-positive strains. cases.json records the inputs and the
commit that wrote the files. The tests compare the library (tests/test_reference.py) and
the FMU (tests/test_fmu.py) with these numbers, so a change of the physics fails them even
where it moves the library and the FMU together. Regenerate only with a commit message
that says why the numbers moved.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
GAUGES = (0.25, 0.5, 0.75, 0.95)
STRAINS = ("xx_inner", "xx_outer", "tt_inner", "tt_outer")
N_MODES = 20

# name -> (Cone keywords in SI, time step [s], number of steps): the grids are whole
# communication steps, so an FMU stepped at dt reaches exactly these times.
CASES = {
    "case1": (dict(h=1.5e-3, beta=math.radians(6.0), V=8.28, R=0.128, E=1.2e11,
                   rho_s=2700.0, nu=0.3, rho=1000.0), 2e-5, 243),
    "case2_V12": (dict(h=0.01, beta=math.radians(10.0), V=12.0, R=1.0, E=2.1e11,
                       rho_s=7850.0, nu=0.3, rho=1000.0), 1e-4, 440),
    "case2_V6": (dict(h=0.01, beta=math.radians(10.0), V=6.0, R=1.0, E=2.1e11,
                      rho_s=7850.0, nu=0.3, rho=1000.0), 2e-4, 440),
    # not in the paper: aluminium, nu = 0.33 (another T table), 8 deg, impulsive (T_im/T1w 0.82)
    "aluminium_8deg": (dict(h=3e-3, beta=math.radians(8.0), V=5.0, R=0.5, E=7.0e10,
                            rho_s=2700.0, nu=0.33, rho=1000.0), 1e-4, 420),
}


def columns(n_modes: int = N_MODES) -> list[str]:
    cols = ["t", "stage", "a", "adot", "F", "w_max"] + [f"b{n}" for n in range(1, n_modes + 1)]
    for k in range(1, len(GAUGES) + 1):
        cols += [f"gauge{k}.w"] + [f"gauge{k}.eps_{s}" for s in STRAINS]
    return cols


def times(name: str) -> np.ndarray:
    _, dt, steps = CASES[name]
    return np.arange(steps + 1) * dt


def compute(name: str) -> dict:
    """The columns of one case from a fresh library run, {column: array}."""
    import model
    cone = model.Cone(**CASES[name][0])
    res = model.simulate(cone, n_modes=N_MODES, t_eval=times(name))
    out = {"t": res.t, "stage": res.stage.astype(float), "a": res.a, "adot": res.adot,
           "F": res.F, "w_max": res.w_max()}
    for n in range(N_MODES):
        out[f"b{n + 1}"] = res.b[:, n]
    x = np.array(GAUGES) * cone.R
    w, eps = res.w(x), res.strains(x)
    for k in range(len(GAUGES)):
        out[f"gauge{k + 1}.w"] = w[:, k]
        for s in STRAINS:
            out[f"gauge{k + 1}.eps_{s}"] = eps[s][:, k]
    return out


def load(name: str) -> dict:
    """A reference CSV as {column: array}."""
    with open(HERE / f"{name}.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    head, body = rows[0], np.array(rows[1:], dtype=float)
    return {c: body[:, i] for i, c in enumerate(head)}


def cone_of(name: str):
    import model
    return model.Cone(**CASES[name][0])


def _write(name: str, data: dict) -> None:
    with open(HERE / f"{name}.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns())
        for row in np.column_stack([data[c] for c in columns()]):
            writer.writerow([repr(float(v)) for v in row])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", action="store_true", help="regenerate the CSVs")
    args = parser.parse_args(argv)
    for name in CASES:
        data = compute(name)
        if args.write:
            _write(name, data)
            continue
        ref, worst = load(name), 0.0
        for c in columns():
            scale = max(np.abs(ref[c]).max(), 1e-300)
            err = float(np.abs(data[c] - ref[c]).max() / scale)
            worst = max(worst, err)
        print(f"{name}: largest difference {worst:.3g} of a column's largest value")
    if args.write:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=HERE).stdout.strip()
        meta = {"written_by": "tests/reference/make_reference.py --write",
                "date": datetime.date.today().isoformat(), "commit": commit,
                "n_modes": N_MODES, "model": "shell", "method": "radau13 (library default)",
                "rtol": 1e-9, "gauges_x_rel": GAUGES,
                "cases": {n: {"cone": c, "dt": dt, "steps": s} for n, (c, dt, s) in
                          CASES.items()}}
        (HERE / "cases.json").write_text(json.dumps(meta, indent=1) + "\n")
        print(f"wrote {len(CASES)} CSVs and cases.json (commit {commit[:10]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
