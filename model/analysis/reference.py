"""Reference models for comparison and for choosing a fidelity.

* rigid cone (closed form): a = 4 t / pi, F = 16 a^2 / pi in the paper's scales, i.e.
  a = 4 V t / (pi sin beta) and F = 16 rho V^2 a^2 / (pi sin beta) (NOTES erratum 1),
  pressure (3.43); everything stops at t = pi/4 T_sc, when a = R.
* quasi-static: the rigid cone's pressure applied to the static shell, no inertia:
  (D + delta T) b = alpha gamma p_n with p_n = int p^(R) psi_n r dr = (8 a^2 / pi^2) Q_n(a).
* Scolan's plate: the full coupled model with delta = 0 (`simulate(..., model="plate")`).
* dynamic amplification factor DAF = max elastic response / max quasi-static response,
  for the largest deflection and for the strain at a gauge.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.cone import Cone
from ..core.tables import get_tables
from ..dynamics import loads
from ..results import default_times, run

__all__ = ["rigid_cone", "quasi_static", "dynamic_amplification"]


def rigid_cone(cone: Cone, t) -> dict:
    """Closed-form rigid cone: a [m], adot [m/s], F [N] at times t [s]."""
    tau = np.asarray(t, dtype=float) / cone.T_sc
    a = loads.rigid_wetted_radius(tau)
    impact = tau < math.pi / 4
    B = np.where(impact, loads.rigid_singular_coefficient(a), 0.0)
    no_modes = np.zeros(np.shape(a) + (1,))
    F = loads.force(a, B, no_modes, no_modes) * cone.F_scale
    adot = np.where(impact, loads.RIGID_ADOT, 0.0) * cone.R / cone.T_sc
    return {"t": np.asarray(t, float), "a": a * cone.R, "adot": adot, "F": F}


def quasi_static(cone: Cone, t, n_modes: int = 20, model: str = "shell") -> dict:
    """Static response of the shell to the rigid cone's load: b [m] (T, N), a [m], F [N]."""
    tables = get_tables(n_modes, cone.nu)
    delta = cone.delta if model == "shell" else 0.0
    rigid = rigid_cone(cone, t)
    a = rigid["a"] / cone.R
    impact = np.asarray(t, float) / cone.T_sc < math.pi / 4
    b = loads.quasi_static_b(tables, cone.alpha, cone.gamma, delta, a) * impact[:, None]
    return {"t": rigid["t"], "a": rigid["a"], "F": rigid["F"], "b": b * cone.w_scale,
            "delta": delta}


def dynamic_amplification(cone: Cone, n_modes: int = 20, gauge_x: float | None = None,
                          strain: str = "xx_outer", t_end: float | None = None,
                          n_times: int = 1201, **solver_options) -> dict:
    """DAF for the largest deflection and for `strain` at the gauge x [m] (default 0.95 R).

    The elastic response runs through the impact stage and the penetration stage up to t_end
    (default 3 T_sc), where the largest response of an impulsive impact occurs."""
    gauge_x = 0.95 * cone.R if gauge_x is None else gauge_x
    t = default_times(cone, t_end, n_times)
    res = run(cone, n_modes=n_modes, t_eval=t, **solver_options)
    qs = quasi_static(cone, t, n_modes)
    tables = get_tables(n_modes, cone.nu)
    x = np.linspace(0.0, 1.0, 401)
    psi = tables.modes.psi(x)
    w_el = np.abs(res.b @ psi).max()
    w_qs = np.abs(qs["b"] @ psi).max()
    ops = tables.mode_integrals([gauge_x / cone.R]).strain_operators(cone.delta)
    e_el = np.abs(res.b @ ops[strain]).max()
    e_qs = np.abs(qs["b"] @ ops[strain]).max()
    return {"deflection": w_el / w_qs, "strain": e_el / e_qs, "w_max": w_el, "w_max_qs": w_qs,
            "gauge_x": gauge_x, "strain_name": strain}
