"""Integrators of the impact stage in the variable a, chosen by name (METHODS).

* "paper-rk4": the paper's classical RK4 at a fixed step da (§4.2), rk4.py.
* "radau" (order 5), "radau9", "radau13" (the default): Radau IIA with 3, 5 and 7 stages,
  radau.py; their Newton iteration runs in the compiled kernel (kernel.py) where available.
* "RK45", "DOP853", "Radau", "BDF", "LSODA": scipy.integrate's solvers, scipy_adapter.py.

Every method is a Stepper stepping a System (base.py states both contracts).
"""

from __future__ import annotations

import functools

from .base import (ATOL_RANGE, DA_RANGE, DEFAULT_RTOL, RTOL_RANGE, Step, Stepper,
                   check_options)
from .radau import RadauIIA
from .rk4 import RK4
from .scipy_adapter import SCIPY_METHODS, ScipyStepper

__all__ = ["METHODS", "DEFAULT_METHOD", "DEFAULT_RTOL", "Step", "Stepper", "make_stepper",
           "check_options", "max_rtol", "restartable", "RTOL_RANGE", "ATOL_RANGE", "DA_RANGE"]

DEFAULT_METHOD = "radau13"        # order 13: see radau.py and docs/performance.md

# The three Radau IIA methods. The order-5 one keeps the step control on which the fidelity
# plan's tables were calibrated (RADAU5's constants, no hold after a rejection, no cold
# restart, numpy's linear algebra): its steps are those of the Radau5 class it replaces.
_RADAU = {"radau": dict(stages=3, max_rtol=1.0, hold_after_rejection=False,
                        cold_restart=False, scaling="hairer", backend="numpy"),
          "radau9": dict(stages=5, max_rtol=1.0),      # no cap: loose rtols not measured
          "radau13": dict(stages=7, max_rtol=1e-5)}

METHODS = {
    "paper-rk4": RK4,
    **{name: functools.partial(RadauIIA, **settings) for name, settings in _RADAU.items()},
    **{name: functools.partial(ScipyStepper, method=name) for name in SCIPY_METHODS},
}


def max_rtol(method: str) -> float:
    """The loosest rtol `method` runs at: a looser one is run at this (RadauIIA); 1.0 where
    there is no such cap."""
    return _RADAU.get(method, {}).get("max_rtol", 1.0)


def restartable(method: str) -> bool:
    """Whether `method`'s stepper can go on from a new start in the middle of a run
    (Stepper.can_restart): what a speed known only up to some time (an input, the last of
    a speed's samples) needs where a step passes that time."""
    cls = METHODS[method]
    return getattr(cls, "func", cls).can_restart


def make_stepper(method: str, system, y0, **options) -> Stepper:
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    return METHODS[method](system, y0, **options)
