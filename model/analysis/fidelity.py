"""Choose the cheapest model that meets a tolerance: `plan(cone, outputs, rtol)`; and
`simulate`, a run with that choice.

Candidates, cheapest first: the rigid cone (closed form, b = 0), the quasi-static shell (the
rigid cone's load on the static shell, one linear solve per output time), Scolan's plate
(delta = 0) and the full shell, the last two integrated with N modes by the order-5 Radau IIA
("radau") or by radau13 (order 13, the library's default) at a relative tolerance
`solver_rtol`. `plan` predicts the error of every candidate (model, N, method, solver_rtol)
from cheap estimates, never from a run (one "decoupled linear dynamic" estimate: the rigid
cone's load on the shell's wet modes, solved exactly), and returns the cheapest one whose
predicted error is within the tolerance, with the reason. docs/fidelity.md defines the
errors ("history" and "peak" of force, deflection and strain against the full shell with
n_modes_max modes), the estimates and the predicted error and cost; the calibrated constants
are read from fidelity_calibration.json (bench/calibrate_fidelity.py writes it, with the
date, machine, commit and settings it came from). `plan(...)` takes about 10-40 ms (tables
cached).
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import linalg

from ..core.checks import check_positive_int, check_real
from ..core.cone import Cone
from ..core.tables import N_MAX, get_tables
from ..core.wetdry import regime as _regime
from ..results import Result, run

__all__ = ["Plan", "plan", "errors", "summarize", "simulate", "resolve", "estimate",
           "predictors", "OUTPUTS", "METRICS", "FIDELITIES", "MODEL_ORDER", "N_LADDER",
           "RTOL_LADDERS", "GAUGE_X_REL", "CALIBRATION"]

OUTPUTS = ("force", "deflection", "strain")
METRICS = ("history", "peak")
FIDELITIES = ("auto", "rigid", "quasistatic", "plate", "shell")
MODEL_ORDER = ("rigid", "quasistatic", "plate", "shell")     # by fidelity, lowest first
GAUGE_X_REL = 0.95
T_END = 3.0                       # horizon of the error definition, in T_sc
N_TIMES = 601                     # output times of the error definition
N_LADDER = (4, 6, 8, 10, 12, 14, 16, 20, 24, 30, 40, 50, 60, 80, 100, 120, 160, 200)
REFERENCE_RTOL = 1e-9             # the converged reference of the calibration
REFERENCE_METHOD = "radau"

# ------------------------------------------------------------------ calibrated constants
# From fidelity_calibration.json, written by bench/calibrate_fidelity.py (the file records the
# date, machine, commit and settings of the calibration).
CALIBRATION_FILE = Path(__file__).with_name("fidelity_calibration.json")


def _tuples(x):
    if isinstance(x, dict):
        return {k: _tuples(v) for k, v in x.items()}
    return tuple(_tuples(v) for v in x) if isinstance(x, list) else x


CALIBRATION = _tuples(json.loads(CALIBRATION_FILE.read_text()))
RTOL_LADDERS = CALIBRATION["rtol_ladders"]      # the solver rtols planned per integrator
RTOL_LADDER = RTOL_LADDERS["radau"]
# the largest error (times the margin) at each rtol of the integrator's ladder
INT_ERRORS = CALIBRATION["int_error"]
C_TRUNC, C_PLATE, C_QS = CALIBRATION["c_trunc"], CALIBRATION["c_plate"], CALIBRATION["c_qs"]
C_KAPPA, C_F2 = CALIBRATION["c_kappa"], CALIBRATION["c_f2"]
_COST = CALIBRATION["cost"]
# radau13's ladder stops at 1e-5: looser rtols run at 1e-5 (integrate.max_rtol: there its steps
# are limited by Newton failures). Its steps are the 75th percentile at N = 20 on the ladder
# (the quantile radau's steps formula follows), its CPU per step with the compiled kernel;
# its numpy code, which a machine without a C compiler runs, costs ~3.5x that per step: the
# plan then overrates radau13 in cost, which can change which model it picks but not the
# error it predicts.


# --------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Plan:
    """What `plan` chose and why. `simulate_options()` gives the keywords for `simulate`."""
    model: str
    n_modes: int
    method: str
    solver_rtol: float | None
    reason: str
    predicted_error: float
    predicted_cost: float
    tolerance: float = 0.05
    outputs: tuple = OUTPUTS
    metric: str = "history"
    time_ratio: float = math.nan
    regime: str = ""
    meets_tolerance: bool = True
    predicted_errors: tuple = ()          # ((output, error), ...) of the chosen candidate
    alternatives: tuple = field(default=(), compare=False, repr=False)
    """((model, n_modes, solver_rtol, predicted_error, predicted_cost), ...): the cheapest
    feasible candidate of each model, for the record"""

    def simulate_options(self) -> dict:
        opts = {"model": self.model, "n_modes": self.n_modes}
        if self.solver_rtol is not None:
            opts.update(method=self.method, rtol=self.solver_rtol)
        return opts


def _check_outputs(outputs) -> tuple:
    if isinstance(outputs, str):
        outputs = (outputs,)
    try:
        outputs = tuple(outputs)
    except TypeError:
        raise TypeError(f"outputs must be a sequence of {OUTPUTS}, got {outputs!r}") from None
    if not outputs:
        raise ValueError(f"outputs must name at least one of {OUTPUTS}")
    for o in outputs:
        if o not in OUTPUTS:
            raise ValueError(f"outputs must be among {OUTPUTS}, got {o!r}")
    return tuple(o for o in OUTPUTS if o in outputs)


def _check_tolerance(name: str, value) -> float:
    value = check_real(name, value, "in (0, 1)")
    if not (0.0 < value < 1.0):
        raise ValueError(f"{name} must be in (0, 1) (a relative error), got {value!r}")
    return value


def _check_metric(metric) -> str:
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    return metric


def _interp_rtol(table, rtol: float, ladder=RTOL_LADDER) -> float:
    """Table entry at rtol (log-log interpolation on the ladder, linear below it, the
    loosest entry above it)."""
    if rtol in ladder:
        return float(table[ladder.index(rtol)])
    lad = np.log(ladder[::-1])
    val = np.log(np.asarray(table[::-1]))
    x = math.log(rtol)
    if x <= lad[0]:
        return float(math.exp(val[0]) * rtol / ladder[-1])
    if x >= lad[-1]:
        return float(table[0])
    return float(math.exp(np.interp(x, lad, val)))


def _int_error(method: str, metric: str, output: str, rtol: float) -> float:
    return _interp_rtol(INT_ERRORS[method][metric][output], rtol, RTOL_LADDERS[method])


def predicted_cost(model: str, n_modes: int, rtol: float | None,
                   n_times: int = N_TIMES, method: str = "radau") -> float:
    """CPU seconds of a run (calibration machine; see the module docstring)."""
    c = _COST
    if model in ("rigid", "quasistatic"):
        return n_times * c["out_closed"] * (1.0 if model == "rigid" else 1.6)
    per_step = c["step"] + c["step_n2"] * n_modes**2
    if method == "radau":
        steps = (c["steps_min"] + c["steps_k"] * rtol ** -c["steps_q"]) * \
            (1.0 + n_modes / c["steps_n"])
    else:
        # radau13: the calibrated steps at N = 20 and CPU per step at N = 20, carried to
        # other N as radau's are
        steps = _interp_rtol(c["steps_radau13"], rtol, RTOL_LADDERS["radau13"]) * \
            (1.0 + n_modes / c["steps_n"]) / (1.0 + 20 / c["steps_n"])
        per_step *= c["step_radau13"] / (c["step"] + c["step_n2"] * 20**2)
    return n_times * c["out"] + steps * per_step


# ------------------------------------------------------------------ the DLD estimate
def _duhamel(omega, t, load):
    """x'' + omega^2 x = load(t), x(0) = x'(0) = 0, load piecewise linear on the grid t:
    x and x' at the grid times, exact for that load (one column per oscillator)."""
    t0, t1 = t[:-1, None], t[1:, None]
    slope = (load[1:] - load[:-1]) / (t1 - t0)
    icpt = load[:-1] - slope * t0

    c, s = np.cos(omega * t[:, None]), np.sin(omega * t[:, None])     # once for the grid

    def primitive(tt, c, s):
        return (icpt * s / omega + slope * (tt * s / omega + c / omega**2),
                -icpt * c / omega + slope * (-tt * c / omega + s / omega**2))
    c1, s1 = primitive(t1, c[1:], s[1:])
    c0, s0 = primitive(t0, c[:-1], s[:-1])
    zero = np.zeros((1, len(omega)))
    Ic = np.vstack([zero, np.cumsum(c1 - c0, axis=0)])
    Is = np.vstack([zero, np.cumsum(s1 - s0, axis=0)])
    return (s * Ic - c * Is) / omega, c * Ic + s * Is


@functools.lru_cache(maxsize=64)
def _operators(n_modes: int, nu: float, gauge: float):
    tables = get_tables(n_modes, nu)
    psi = tables.modes.psi(np.linspace(0.0, 1.0, 101))
    return tables, psi, tables.mode_integrals([gauge])


@functools.lru_cache(maxsize=64)
def _impact_grid(n_modes: int, nu: float, n_impact: int):
    """a on the estimate's impact-stage grid, Q and Q' there, and Q(1): the same for every
    cone with these N and nu (a = t / t_im), so a plan, which estimates 9 (N, delta) pairs,
    looks them up instead of interpolating each time. Read-only."""
    hydro = get_tables(n_modes, nu).hydro
    a1 = np.linspace(0.0, 1.0, n_impact + 1)
    QdQ = hydro.interp(a1)
    out = (a1, np.ascontiguousarray(QdQ[..., 0]), np.ascontiguousarray(QdQ[..., 1]),
           hydro.Q(1.0))
    for x in out:
        x.flags.writeable = False
    return out


def estimate(cone: Cone, n_modes: int = 20, delta: float | None = None,
             gauge: float = GAUGE_X_REL, t_end: float = T_END, n_impact: int = 120,
             n_free: int = 240) -> dict:
    """The decoupled linear dynamic (DLD) estimate in the paper's scales (see the module
    docstring): histories of w_max and the gauge strain, their quasi-static counterparts,
    the Wagner denominator and numerator along the impact stage, and F2."""
    delta = cone.delta if delta is None else float(delta)
    tables, psi, integrals = _operators(n_modes, float(cone.nu), float(gauge))
    op = integrals.strain_operators(delta)["xx_outer"][:, 0]
    hydro = tables.hydro
    alpha, gamma = cone.alpha, cone.gamma
    K = tables.K(delta)
    M1 = np.eye(n_modes) + gamma * hydro.S1
    mu, B = linalg.eigh(K, M1)
    omega = np.sqrt(mu / alpha)
    t_im = math.pi / 4
    t1 = np.linspace(0.0, t_im, n_impact + 1)
    a1, Q, dQ, Q_one = _impact_grid(n_modes, float(cone.nu), n_impact)
    p = gamma * (8.0 * a1[:, None] ** 2 / math.pi**2) * Q
    C, Cdot = _duhamel(omega, t1, p @ B)
    t2 = np.linspace(0.0, max(t_end - t_im, 1e-9), n_free + 1)[1:]
    c2, s2 = np.cos(np.outer(t2, omega)), np.sin(np.outer(t2, omega))
    C2 = C[-1] * c2 + Cdot[-1] / omega * s2
    b = np.vstack([C, C2]) @ B.T
    n1 = len(t1)
    bdot = Cdot @ B.T
    # static response: K^-1 = B diag(1/mu) B^T (B^T M1 B = I, B^T K B = diag(mu))
    b_qs = np.vstack([((p @ B) * (alpha / mu)) @ B.T, np.zeros((len(t2), n_modes))])
    num = 1.0 - (Q * bdot).sum(axis=1)
    den = 0.25 * math.pi + (dQ * b[:n1]).sum(axis=1)
    M1_Q1 = np.linalg.solve(M1, Q_one)
    return {"t": np.concatenate([t1, t_im + t2]), "n_impact": n1,
            "w": np.abs(b @ psi).max(axis=1), "strain": b @ op,
            "w_qs": np.abs(b_qs @ psi).max(axis=1), "strain_qs": b_qs @ op,
            "num": num, "den": den, "omega": omega,
            "F2": float(gamma * abs(hydro.f1 @ M1_Q1))}


def _rel_history(x, y) -> float:
    scale = np.nanmax(np.abs(y))
    return float(np.nanmax(np.abs(x - y)) / scale) if scale > 0 else 0.0


def _rel_peak(x, y) -> float:
    scale = np.nanmax(np.abs(y))
    return float(abs(np.nanmax(np.abs(x)) - scale) / scale) if scale > 0 else 0.0


def predictors(cone: Cone, n_modes_max: int = 20, ladder=None, gauge: float = GAUGE_X_REL,
               t_end: float = T_END) -> dict:
    """The raw estimates the plan's rule scales (module docstring): for each N of the ladder
    the DLD truncation tr[N] = {deflection, strain, force}, and the model terms."""
    full = estimate(cone, n_modes_max, gauge=gauge, t_end=t_end)
    plate = estimate(cone, n_modes_max, delta=0.0, gauge=gauge, t_end=t_end)
    den_min = float(np.min(full["den"]))
    num_min = float(np.min(full["num"]))
    kappa = (0.25 * math.pi) / den_min - 1.0 if den_min > 0 else math.inf
    ladder = [n for n in (N_LADDER if ladder is None else ladder) if n < n_modes_max]
    trunc = {}
    static = {}
    for n in ladder:
        e = estimate(cone, n, gauge=gauge, t_end=t_end)
        tr_e = _rel_history(e["strain"], full["strain"])
        trunc[n] = {"deflection": _rel_history(e["w"], full["w"]), "strain": tr_e,
                    "force": tr_e}
        static[n] = {"deflection": _rel_peak(e["w_qs"], full["w_qs"]),
                     "strain": _rel_peak(e["strain_qs"], full["strain_qs"])}
    trunc[n_modes_max] = {o: 0.0 for o in OUTPUTS}
    static[n_modes_max] = {"deflection": 0.0, "strain": 0.0}
    return {
        "time_ratio": float(full["omega"][0] / 8.0),
        "kappa": kappa, "den_min": den_min, "num_min": num_min, "F2": full["F2"],
        "qs_dyn": {"deflection": _rel_peak(full["w_qs"], full["w"]),
                   "strain": _rel_peak(full["strain_qs"], full["strain"])},
        "plate_history": {"deflection": _rel_history(plate["w"], full["w"]),
                          "strain": _rel_history(plate["strain"], full["strain"]),
                          "force": _rel_history(plate["w"], full["w"])},
        "plate_peak": {"deflection": _rel_peak(plate["w_qs"], full["w_qs"]),
                       "strain": _rel_peak(plate["strain_qs"], full["strain_qs"]),
                       "force": _rel_peak(plate["w_qs"], full["w_qs"])},
        "trunc": trunc, "static_trunc": static,
    }


def _model_error(model: str, output: str, metric: str, pred: dict, n_modes: int) -> float:
    """The error of `model` itself (no truncation or integration error of the shell)."""
    kappa, F2 = pred["kappa"], pred["F2"]
    if model == "shell":
        return 0.0
    if model == "plate":
        table = pred["plate_history"] if metric == "history" else pred["plate_peak"]
        return C_PLATE[metric][output] * table[output]
    if output == "force":                     # rigid and quasi-static share the rigid load
        if metric == "history":
            return C_F2 * max(F2, kappa)
        return C_KAPPA * kappa
    if model == "rigid":
        return 1.0                            # b = 0
    if metric == "history":
        return 1.0                            # no free vibration after t_im
    return C_QS[output] * (pred["qs_dyn"][output] + kappa) + \
        pred["static_trunc"][n_modes][output]


def _candidate_error(model, n_modes, rtol, outputs, metric, pred, method="radau") -> dict:
    out = {}
    for o in outputs:
        e = _model_error(model, o, metric, pred, n_modes)
        if model in ("plate", "shell"):
            e += C_TRUNC[metric][o] * pred["trunc"][n_modes][o]
            e += _int_error(method, metric, o, rtol)
        out[o] = e
    return out


def plan(cone: Cone, outputs=OUTPUTS, rtol: float = 0.05, n_modes_max: int = 20,
         metric: str = "history", models=MODEL_ORDER, n_times: int = N_TIMES,
         gauge_x: float | None = None) -> Plan:
    """The cheapest of rigid / quasistatic / plate / shell (with N <= n_modes_max, the
    integrator radau or radau13 and its solver_rtol) whose predicted error on `outputs`
    ("force", "deflection", "strain") is within `rtol` (relative, in (0, 1)) under `metric`
    ("history" or "peak"), against the full shell with n_modes_max modes. See the module
    docstring for the rule.

    If no candidate is predicted to meet the tolerance, the most accurate candidate (the
    shell at n_modes_max, the tightest rtol) is returned with meets_tolerance=False."""
    if not isinstance(cone, Cone):
        raise TypeError(f"cone must be a model.Cone, got {type(cone).__name__}")
    outputs = _check_outputs(outputs)
    tol = _check_tolerance("rtol", rtol)
    metric = _check_metric(metric)
    n_modes_max = check_positive_int("n_modes_max", n_modes_max, 2, N_MAX)
    models = tuple(models)
    for m in models:
        if m not in MODEL_ORDER:
            raise ValueError(f"models must be among {MODEL_ORDER}, got {m!r}")
    if not models:
        raise ValueError(f"models must name at least one of {MODEL_ORDER}")
    n_times = check_positive_int("n_times", n_times, 1)
    gauge = GAUGE_X_REL if gauge_x is None else check_real("gauge_x", gauge_x) / cone.R
    if not (0.0 < gauge <= 1.0):
        raise ValueError(f"gauge_x must lie in (0, R], got {gauge_x!r}")

    pred = predictors(cone, n_modes_max, gauge=gauge)
    ratio = pred["time_ratio"]
    reg = _regime(ratio)
    ns = sorted(pred["trunc"])
    candidates = []                  # (model, N, solver rtol, errors, cost, method)
    for m in models:
        if m in ("rigid", "quasistatic"):
            for n in ([n_modes_max] if m == "rigid" else ns):
                errs = _candidate_error(m, n, None, outputs, metric, pred)
                candidates.append((m, n, None, errs, predicted_cost(m, n, None, n_times),
                                   "closed-form"))
                if m == "rigid":
                    break
        else:
            for method, ladder in RTOL_LADDERS.items():
                for n in ns:
                    for r in ladder:
                        errs = _candidate_error(m, n, r, outputs, metric, pred, method)
                        candidates.append((m, n, r, errs,
                                           predicted_cost(m, n, r, n_times, method), method))
    rank = {m: i for i, m in enumerate(MODEL_ORDER)}
    feasible = [c for c in candidates if max(c[3].values()) <= tol]
    # cheapest first; at equal cost (within 2 %) the more faithful model, then more modes,
    # then the order-5 radau (on which the plan was first proven)
    key = lambda c: (round(math.log(c[4]) / math.log(1.02)), -rank[c[0]], -c[1],
                     c[5] != "radau", -(c[2] or 1.0))
    if feasible:
        best = min(feasible, key=key)
        meets = True
    else:
        best = min((c for c in candidates if c[0] == "shell" or c[0] == models[-1]),
                   key=lambda c: (max(c[3].values()), c[4]))
        meets = False
    alternatives = []
    for m in models:
        pool = [c for c in feasible if c[0] == m]
        if pool:
            c = min(pool, key=key)
            alternatives.append((m, c[1], c[2], max(c[3].values()), c[4]))
    err = max(best[3].values())
    reason = _reason(best, meets, tol, outputs, metric, ratio, reg, pred, alternatives,
                     n_modes_max)
    return Plan(model=best[0], n_modes=best[1], method=best[5],
                solver_rtol=best[2], reason=reason, predicted_error=err,
                predicted_cost=best[4], tolerance=tol, outputs=outputs, metric=metric,
                time_ratio=ratio, regime=reg, meets_tolerance=meets,
                predicted_errors=tuple(best[3].items()), alternatives=tuple(alternatives))


def _reason(best, meets, tol, outputs, metric, ratio, reg, pred, alternatives, n_max) -> str:
    m, n, r, errs, cost, method = best
    what = f"{m}" + ("" if r is None else f" with N={n}, {method} rtol={r:g}")
    parts = [f"T_im/T_1^(w) = {ratio:.3g} ({reg} regime)"]
    worst = max(errs, key=errs.get)
    if meets:
        parts.append(f"{what} is the cheapest model predicted within {tol:g} on "
                     f"{'/'.join(outputs)} ({metric}): predicted error {errs[worst]:.2g} "
                     f"({worst}), predicted cost {cost:.3g} s")
    else:
        parts.append(f"no model is predicted within {tol:g} on {'/'.join(outputs)} "
                     f"({metric}); the most accurate candidate, {what}, is predicted at "
                     f"{errs[worst]:.2g} ({worst})")
    cheaper = [a for a in MODEL_ORDER if a in ("rigid", "quasistatic", "plate")
               and MODEL_ORDER.index(a) < MODEL_ORDER.index(m)]
    if cheaper and meets:
        parts.append("cheaper models are predicted outside the tolerance")
    if metric == "history" and m == "shell" and "rigid" not in [a[0] for a in alternatives]:
        parts.append(f"rigid/quasi-static miss the free vibration after t* (release force "
                     f"{pred['F2']:.2f} of the peak)")
    if pred["den_min"] <= 0.05 or pred["num_min"] <= -0.15:
        parts.append("warning: the estimate brings the Wagner condition (3.37) close to "
                     f"failure (min denominator {pred['den_min']:.3g}, min numerator "
                     f"{pred['num_min']:.3g}); the shell may raise WagnerBreakdown")
    if m in ("plate", "shell") and n < n_max:
        parts.append(f"N={n} of at most {n_max} modes (predicted truncation "
                     f"{max(C_TRUNC[metric][o] * pred['trunc'][n][o] for o in outputs):.2g})")
    return "; ".join(parts)


# ------------------------------------------------------------------- measuring errors
def summarize(result, gauge_x: float | None = None) -> dict:
    """The histories `errors` compares, from a `simulate` Result: t, F, w_max, strain (gauge
    xx_outer, default x = 0.95 R), t_star [s] (the rigid cone's for the closed forms)."""
    cone = result.cone
    gauge_x = GAUGE_X_REL * cone.R if gauge_x is None else gauge_x
    t_star = result.t_star
    if t_star is None:
        t_star = math.pi / 4 * cone.T_sc
    return {"t": np.asarray(result.t), "F": np.asarray(result.F), "w_max": result.w_max(),
            "strain": result.strains([gauge_x])["xx_outer"][:, 0], "t_star": t_star}


def errors(run, reference, outputs=OUTPUTS, metric: str = "history") -> dict:
    """Measured relative errors of `run` against `reference` (module docstring): both are
    `simulate` Results or dicts with t, F, w_max, strain, t_star on the same times."""
    outputs = _check_outputs(outputs)
    metric = _check_metric(metric)
    run = run if isinstance(run, dict) else summarize(run)
    ref = reference if isinstance(reference, dict) else summarize(reference)
    if len(run["t"]) != len(ref["t"]) or not np.allclose(run["t"], ref["t"], rtol=1e-12,
                                                         atol=0.0):
        raise ValueError("run and reference must be sampled at the same times")
    out = {}
    for o in outputs:
        key = {"force": "F", "deflection": "w_max", "strain": "strain"}[o]
        y, y_ref = np.asarray(run[key]), np.asarray(ref[key])
        scale = np.abs(y_ref).max()
        if metric == "peak":
            out[o] = float(abs(np.abs(y).max() - scale) / scale)
            continue
        keep = np.ones(len(y), bool)
        shift = 0.0
        if o == "force":
            lo, hi = sorted((run["t_star"], ref["t_star"]))
            keep = ~((ref["t"] >= lo) & (ref["t"] < hi))
            shift = abs(run["t_star"] - ref["t_star"]) / ref["t_star"]
        diff = np.abs(y - y_ref)[keep]
        out[o] = float(max(diff.max() / scale if diff.size else 0.0, shift))
    return out


# ----------------------------------------------------------------- simulate(fidelity=)
def resolve(cone: Cone, fidelity, tolerance, model: str, n_modes: int, options: dict,
            metric: str = "history", models=MODEL_ORDER):
    """The `simulate` keywords for `fidelity`: (model, n_modes, options, plan or None).

    fidelity None leaves everything as given; "rigid", "quasistatic", "plate", "shell" set
    model; "auto" runs `plan(cone, rtol=tolerance, n_modes_max=n_modes)` and uses its model,
    N, method and solver rtol; a `Plan` is used as it is."""
    tolerance = _check_tolerance("tolerance", tolerance)
    if fidelity is None:
        return model, n_modes, options, None
    if isinstance(fidelity, Plan):
        chosen = fidelity
    else:
        if not isinstance(fidelity, str) or fidelity not in FIDELITIES:
            raise ValueError(f"fidelity must be one of {FIDELITIES} (or a model.fidelity.Plan),"
                             f" got {fidelity!r}")
        if model not in (None, "shell") and model != fidelity:
            raise ValueError(f"give either model={model!r} or fidelity={fidelity!r}, not both")
        if fidelity != "auto":
            return fidelity, n_modes, options, None
        if "method" in options or "rtol" in options or "da" in options:
            raise ValueError("fidelity='auto' chooses the method and its rtol; do not pass "
                             "method, rtol or da with it")
        chosen = plan(cone, rtol=tolerance, n_modes_max=n_modes, metric=metric, models=models)
    opts = dict(options)
    opts.pop("method", None)
    so = chosen.simulate_options()
    model, n_modes = so.pop("model"), so.pop("n_modes")
    opts.update(so)
    return model, n_modes, opts, chosen


def simulate(cone: Cone, n_modes: int = 20, t_end: float | None = None, t_eval=None,
             method: str | None = None, model: str = "shell", fidelity=None,
             tolerance: float = 0.05, metric: str = "history", **options) -> Result:
    """Run the water entry of `cone` and sample it at `t_eval` [s] (default: 601 points up to
    t_end, which defaults to 3 T_sc). `method` and `options` go to `model.Solver`.

    fidelity: None (use `model`); "rigid", "quasistatic", "plate" or "shell" (as model=);
    "auto": plan(cone, rtol=tolerance, n_modes_max=n_modes, metric=metric) chooses the
    model, N and the solver rtol, and `result.plan` says why; or a Plan to use.
    tolerance: relative error in (0, 1) for "auto" (this module's docstring defines it).

    Raises ValueError or TypeError for an invalid input (the message names the parameter,
    its value and the allowed range), WagnerBreakdown if the Wagner condition fails during the
    impact stage and SolverError if the integration fails."""
    if not isinstance(cone, Cone):
        raise TypeError(f"cone must be a model.Cone, got {type(cone).__name__}")
    if method is not None:
        options["method"] = method
    model, n_modes, options, chosen = resolve(cone, fidelity, tolerance, model, n_modes,
                                              options, metric)
    res = run(cone, n_modes=n_modes, t_end=t_end, t_eval=t_eval, model=model, **options)
    res.plan = chosen
    return res
