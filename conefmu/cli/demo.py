"""`conefmu demo`: build the FMU, step it through fmpy for case 2 at V = 12 m/s, and compare it
with direct calls of `model`: out/demo.csv, out/*.png and the largest difference printed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._common import overlay_plots, relative_differences, write_pairs_csv

GAUGES = (0.25, 0.5, 0.75, 0.95)
HELP = ("build the FMU, run it through fmpy for case 2 at V = 12 m/s and compare with the "
        "model: out/demo.csv and plots")


def run_demo(out="out", dist="dist", n_max: int = 20, stop_time: float = 0.04,
             step: float = 1e-4) -> dict:
    import fmpy

    import model
    from conefmu.build import build

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fmu = build(dist, n_max)
    print(f"built {fmu}")
    r = fmpy.simulate_fmu(str(fmu), stop_time=stop_time, step_size=step, output_interval=step)
    t = r["time"]
    cone = model.Cone()
    direct = model.simulate(cone, n_modes=20, t_eval=t)
    strains = direct.strains(np.array(GAUGES) * cone.R)
    pairs = {"a [m]": (r["a"], direct.a), "F [N]": (r["F"], direct.F),
             "w_max [m]": (r["w_max"], direct.w_max())}
    for k in range(len(GAUGES)):
        for name in ("xx_inner", "xx_outer", "tt_inner", "tt_outer"):
            pairs[f"gauge{k + 1}.eps_{name} [1]"] = (r[f"gauge{k + 1}.eps_{name}"],
                                                     strains[name][:, k])
    for n in range(20):
        pairs[f"b[{n + 1}] [m]"] = (r[f"b[{n + 1}]"], direct.b[:, n])
    diffs = relative_differences(pairs)
    write_pairs_csv(out / "demo.csv", t, pairs, ("fmu", "model"),
                    extra={"stage": [int(s) for s in r["stage"]]})
    _plots(out, t, pairs, cone)
    worst = max(diffs, key=diffs.get)
    print(f"wrote {out / 'demo.csv'} and {len(list(out.glob('*.png')))} plots in {out}/")
    print(f"t* = {direct.t_star * 1e3:.4f} ms, max F = {direct.F.max() / 1e6:.4f} MN, "
          f"max w = {direct.w_max().max() * 1e3:.4f} mm")
    print(f"largest FMU - model difference: {diffs[worst]:.3g} (relative, in {worst})")
    return diffs


def _plots(out, t, pairs, cone):
    groups = {"a.png": ["a [m]"], "F.png": ["F [N]"], "w_max.png": ["w_max [m]"],
              "gauge_strains.png": [k for k in pairs if k.startswith("gauge") and "outer" in k]}
    overlay_plots(out, t, pairs, groups, ("FMU", "model (direct)"),
                  f"case 2, V = {cone.V:g} m/s: FMU through fmpy vs direct model",
                  vline=np.pi / 4 * cone.T_sc)


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="out", help="folder for the CSV and plots (out)")
    parser.add_argument("--dist", default="dist", help="folder for the FMU (dist)")
    parser.add_argument("--stop-time", type=float, default=0.04, help="stop time [s] (0.04)")
    parser.add_argument("--step", type=float, default=1e-4,
                        help="communication step [s] (1e-4)")


def run(args) -> int:
    diffs = run_demo(args.out, args.dist, stop_time=args.stop_time, step=args.step)
    return 0 if max(diffs.values()) < 1e-9 else 1
