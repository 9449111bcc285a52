"""The coupled drop's figures (issue 17): ConeFMU + DropBody in libcosim against the
monolithic model.FreeDrop, case 1 from 1 mm above the water, 4 ms.

* the coupling error (V, z over the run; F away from t*) at mass ratio M / m_a(R) = 100
  and 5 kg (ratio 1.79), plain and corrected exchange, at steps 40, 20, 10, 5 us, and the
  observed order per halving;
* the same without the shell's elastic momentum rate Pdot_e (the error's floor);
* libcosim against FMPy's SSP loop at rtol 1e-9 and 1e-11 (largest difference relative to
  each signal's range);
* ECCO with tolerances 1 W / 1e-3: steps taken, smallest and largest step, error.

    python bench/drop_cosim.py [--quick]

Prints a table and one `SUMMARY {json}` line. --quick: ratio 100 only, three steps.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

import model
from conefmu import cosim
from conefmu.cosim import system

CASE1 = model.Cone.case1()
M_A = 4.0 * CASE1.rho * CASE1.R**3 / 3.0


def errors(run, M):
    """Against model.FreeDrop of case 1 from 1 mm, F away from t* (free_drop_errors)."""
    return cosim.free_drop_errors(run, CASE1, M, z0=1e-3)


def rel_diff(a, b):
    da, db = a.to_arrays(), b.to_arrays()
    return max(float(np.abs(da[k] - db[k]).max() / max(np.abs(db[k]).max(), 1e-300))
               for k in da if k != "t")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    steps = (4e-5, 2e-5, 1e-5) if args.quick else (4e-5, 2e-5, 1e-5, 5e-6)
    masses = {"100": 100 * M_A} if args.quick else {"100": 100 * M_A, "5kg": 5.0}
    summary = {"m_a_R_kg": M_A, "T_sc_s": CASE1.T_sc, "steps_s": list(steps)}
    with tempfile.TemporaryDirectory() as tmp:
        fmus = cosim.build_fmus(Path(tmp), n_max=12)
        for label, M in masses.items():
            cone, body = cosim.drop_parameters(mass=M)
            for scheme in ("plain", "corrected"):
                runs = cosim.run_libcosim_many([
                    {"cone_params": cone, "body_params": body, "step": dt, "t_end": 4e-3,
                     "scheme": scheme, "fmus": fmus} for dt in steps])
                errs = [errors(r, M) for r in runs]
                for q in ("V", "F"):
                    e = [x[q] for x in errs]
                    order = [float(np.log2(e[i] / e[i + 1])) for i in range(len(e) - 1)]
                    summary[f"{label}_{scheme}_{q}_errors"] = e
                    summary[f"{label}_{scheme}_{q}_orders"] = order
                    print(f"ratio {label:>4} {scheme:9} {q}: " + "  ".join(
                        f"{x:.3e}" for x in e) + "   orders " + " ".join(
                        f"{o:.2f}" for o in order))
            # without Pdot_e: the partitioned body misses P_e / M (in this process: a
            # child would import the connections unpatched)
            plain = system._FORCES["plain"]
            system._FORCES["plain"] = (("F", "F"),)
            try:
                runs = cosim.run_libcosim_many([
                    {"cone_params": cone, "body_params": body, "step": dt, "t_end": 4e-3,
                     "fmus": fmus} for dt in steps[-2:]], isolated=False)
            finally:
                system._FORCES["plain"] = plain
            e = [errors(r, M)["V"] for r in runs]
            summary[f"{label}_plain_without_Pdot_e_V_errors"] = e
            print(f"ratio {label:>4} plain without Pdot_e, V at {steps[-2:]}: "
                  + "  ".join(f"{x:.3e}" for x in e))
        cone, body = cosim.drop_parameters(mass=5.0)
        for rtol in (1e-9, 1e-11):
            c = dict(cone, rtol=rtol)
            lib, = cosim.run_libcosim_many([{"cone_params": c, "body_params": body,
                                             "step": 1e-5, "t_end": 4e-4, "fmus": fmus}])
            ssp = cosim.run_fmpy_ssp(c, body, 1e-5, 4e-4, fmus=fmus)
            d = rel_diff(ssp, lib)
            summary[f"masters_diff_rtol_{rtol:g}"] = d
            print(f"libcosim vs FMPy SSP, rtol {rtol:g}: {d:.3e}")
        cone, body = cosim.drop_parameters(mass=100 * M_A)
        run, = cosim.run_libcosim_many([{"cone_params": cone, "body_params": body,
                                         "step": 1e-5, "t_end": 3e-3, "fmus": fmus,
                                         "algorithm": "ecco",
                                         "ecco": {"abs_tolerance": 1.0,
                                                  "rel_tolerance": 1e-3}}])
        h = np.diff(np.r_[0.0, run.t])
        e = errors(run, 100 * M_A)
        summary.update(ecco_steps=len(run.t), ecco_h_min=float(h.min()),
                       ecco_h_max=float(h.max()), ecco_V_error=e["V"], ecco_F_error=e["F"])
        print(f"ECCO ratio 100: {len(run.t)} steps, h {h.min():.3g}..{h.max():.3g} s, "
              f"V {e['V']:.3e}, F {e['F']:.3e}")
    print("SUMMARY " + json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
