"""The paper's integrator (§4.2): classical fourth-order Runge-Kutta in a at a fixed step da,
with cubic Hermite dense output. Explicit: stable only for da below about
2 sqrt(2) (4/pi) sqrt(alpha) / lambda_N^2 (NOTES)."""

from __future__ import annotations

import numpy as np

from .base import Step, Stepper, check_da, hermite

__all__ = ["RK4"]


class RK4(Stepper):
    """Classical RK4 at a fixed step da (the last step lands on a = 1)."""

    def __init__(self, system, y0, da: float = 1e-4, **_):
        super().__init__(system, y0)
        da = check_da(da)
        self.n_steps = int(np.ceil(1.0 / da - 1e-9))
        self.k_step = 0
        self.f = system.point(0.0, self.y).slope
        self.nfev = 1

    def _rhs(self, a, y):
        return self.sys.rhs(np.array([a]), y[None])[0]

    def step(self) -> Step:
        h = 1.0 / self.n_steps
        a, y, k1 = self.a, self.y, self.f
        k2 = self._rhs(a + 0.5 * h, y + 0.5 * h * k1)
        k3 = self._rhs(a + 0.5 * h, y + 0.5 * h * k2)
        a1 = (self.k_step + 1) / self.n_steps
        k4 = self._rhs(a1, y + h * k3)
        y1 = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        end = self.sys.point(a1, y1)
        f1 = end.slope
        step = Step(a, a1, y, y1, coef=hermite(a, a1, y, y1, k1, f1), end=end)
        self.k_step += 1
        self.nsteps += 1
        self.nfev += 4
        self.a, self.y, self.f = a1, y1, f1
        return step
