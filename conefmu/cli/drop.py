"""`conefmu drop`: the coupled drop test in libcosim (ConeFMU with motion = input and
DropBody exchanging force and speed, conefmu.cosim) against the monolithic model.FreeDrop:
out/drop.csv, out/drop_*.png and the largest difference printed. `--scheme iterated` runs
the iterated exchange instead (fmpy with saved FMU states, conefmu.cosim.run_fmpy_iterated:
libcosim never repeats a step)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ._common import (CliError, overlay_plots, positive_int, relative_differences,
                      write_pairs_csv)

HELP = ("run the coupled drop test (ConeFMU + DropBody) in libcosim against the monolithic "
        "free drop: out/drop.csv and plots")

GAUGES = (0.25, 0.5, 0.75, 0.95)          # ConeFMU's default gauges, x/R


def run_drop(out="out", dist="dist", mass: float = 5.0, V0: float = 8.28,
             height: float = 1e-3, step: float = 1e-5, t_end: float = 4e-3,
             scheme: str = "plain", algorithm: str = "fixed", n_modes: int = 12,
             build: bool = True, extrapolate: int = 0) -> dict:
    """Run the drop, write out/drop.csv and the plots; returns {quantity: largest difference
    from the monolithic run, relative to the largest monolithic value} and the run."""
    import model
    from conefmu import cosim

    cone = model.Cone.case1(V=V0)
    try:
        model.FreeDrop(mass).bind(cone, height)       # the body must outweigh its shell
    except ValueError as exc:
        raise CliError(f"--mass: {exc}") from None
    out, dist = Path(out), Path(dist)
    out.mkdir(parents=True, exist_ok=True)
    if build:
        fmus = cosim.build_fmus(dist, n_max=max(n_modes, 1))
        print(f"built {fmus[0]} and {fmus[1]}")
    else:
        fmus = (dist / "ConeFMU.fmu", dist / "DropBody.fmu")
    iterated = scheme == "iterated"
    if iterated and algorithm != "fixed":
        raise CliError("--scheme iterated runs its own fixed steps (fmpy); --algorithm "
                       f"{algorithm} is libcosim's")
    cone_p, body_p = cosim.drop_parameters(cone, mass=mass, height=height, n_modes=n_modes,
                                           scheme="plain" if iterated else scheme,
                                           extrapolate=extrapolate)
    if iterated:
        run, iterations = cosim.run_fmpy_iterated(cone_p, body_p, step, t_end, fmus=fmus)
        algorithm = f"fmpy iterated ({iterations.mean():.2f} cone steps per step)"
    else:
        run = cosim.run_libcosim(cone_p, body_p, step, t_end, scheme=scheme,
                                 algorithm=algorithm, fmus=fmus, isolated=True)
        algorithm = f"libcosim {algorithm}"
    if len(run.t) == 0:
        raise CliError(f"the coupled run made no step: {run.status}")
    ref = model.simulate(cone, n_modes, t_eval=np.r_[0.0, run.t],
                         motion=model.FreeDrop(mass, g=9.81), z0=height)
    eps = ref.strains(np.array(GAUGES) * cone.R)
    pairs = {"V [m/s]": (run.V, ref.V[1:]), "z [m]": (run.z, ref.z[1:]),
             "F [N]": (run.F, ref.F[1:]), "acc [m/s2]": (run.acc, ref.acc[1:])}
    for k in range(len(GAUGES)):
        for name in ("xx_inner", "xx_outer", "tt_inner", "tt_outer"):
            pairs[f"gauge{k + 1}.eps_{name} [1]"] = (run.strains[name][:, k],
                                                     eps[name][1:, k])
    diffs = relative_differences(pairs)
    write_pairs_csv(out / "drop.csv", run.t, pairs, ("cosim", "monolithic"))
    _plots(out, run.t, pairs, mass, step, scheme, algorithm)
    ratio = mass / (4.0 * cone.rho * cone.R**3 / 3.0)
    print(f"wrote {out / 'drop.csv'} and the plots drop_*.png in {out}/")
    print(f"case 1, M = {mass:g} kg (mass ratio M / m_a(R) = {ratio:.4g}), V0 = {V0:g} m/s, "
          f"{scheme} exchange, {algorithm}, step {step:g} s = T_sc / "
          f"{cone.T_sc / step:.4g}, {len(run.t)} steps to {run.t[-1] * 1e3:.4g} ms: "
          f"{run.status}")
    worst = max(("V [m/s]", "z [m]", "F [N]"), key=diffs.get)
    print("largest co-simulation - monolithic difference (relative to the largest "
          "monolithic value): " + ", ".join(f"{k.split()[0]} {diffs[k]:.3g}"
                                             for k in ("V [m/s]", "z [m]", "F [N]")))
    gauge = max((k for k in diffs if k.startswith("gauge")), key=diffs.get)
    print(f"largest: {diffs[worst]:.3g} in {worst.split()[0]}; strains: {diffs[gauge]:.3g} "
          f"in {gauge.split()[0]}")
    return {"diffs": diffs, "run": run}


def _plots(out, t, pairs, mass, step, scheme, algorithm):
    groups = {"drop_V.png": ["V [m/s]"], "drop_z.png": ["z [m]"], "drop_F.png": ["F [N]"],
              "drop_gauge_strains.png": [k for k in pairs if k.startswith("gauge")
                                         and "xx_outer" in k]}
    overlay_plots(out, t, pairs, groups, (algorithm.split(" (")[0],
                                           "model.FreeDrop (monolithic)"),
                  f"coupled drop, case 1, M = {mass:g} kg: {scheme} exchange, {algorithm}, "
                  f"step {step * 1e6:g} us")


def _positive(text: str) -> float:
    import argparse
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="out", help="folder for drop.csv and plots (out)")
    parser.add_argument("--dist", default="dist", help="folder for the FMUs (dist)")
    parser.add_argument("--no-build", action="store_true",
                        help="use the FMUs already in --dist instead of building them")
    parser.add_argument("--mass", type=_positive, default=5.0,
                        help="mass of the whole body [kg] (5)")
    parser.add_argument("--V0", type=_positive, default=8.28,
                        help="speed at the start [m/s] (8.28, the paper's case 1)")
    parser.add_argument("--height", type=_positive, default=1e-3,
                        help="height of the vertex above the water at the start [m] (1e-3)")
    parser.add_argument("--step", type=_positive, default=1e-5,
                        help="communication step [s] (1e-5 = T_sc / 162)")
    parser.add_argument("--t-end", type=_positive, default=4e-3, help="end time [s] (4e-3)")
    parser.add_argument("--scheme", choices=("plain", "corrected", "corrected_interface",
                                             "iterated"),
                        default="plain",
                        help="exchange: plain (F, V), corrected (also m_added, F_rest), "
                             "corrected_interface (m_interface, F_rest_interface: M41) or "
                             "iterated (each step repeated until body and cone agree, in "
                             "fmpy: stable for light bodies, docs/coupling.md section 5)")
    parser.add_argument("--extrapolate", type=int, choices=(0, 1), default=0,
                        help="DropBody's inputs over a step: 0 held, 1 continued linearly")
    parser.add_argument("--algorithm", choices=("fixed", "ecco"), default="fixed",
                        help="libcosim's algorithm: fixed step or ECCO (adaptive)")
    parser.add_argument("--n-modes", type=positive_int, default=12,
                        help="plate modes of the cone (12)")


def run(args) -> int:
    if args.t_end < args.step:
        raise CliError(f"--t-end ({args.t_end:g} s) must be >= --step ({args.step:g} s)")
    result = run_drop(args.out, args.dist, mass=args.mass, V0=args.V0, height=args.height,
                      step=args.step, t_end=args.t_end, scheme=args.scheme,
                      algorithm=args.algorithm, n_modes=args.n_modes,
                      build=not args.no_build, extrapolate=args.extrapolate)
    return 0 if result["run"].ok else 1
