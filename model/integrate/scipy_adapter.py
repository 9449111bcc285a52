"""scipy.integrate's OdeSolver classes ("RK45", "DOP853", "Radau", "BDF", "LSODA") stepping
the impact stage in a from 0 to 1, for comparison (the Jacobian is passed to the implicit
ones)."""

from __future__ import annotations

import copy

import numpy as np

from .base import DEFAULT_RTOL, Step, Stepper, check_atol, check_rtol

__all__ = ["ScipyStepper", "SCIPY_METHODS"]

SCIPY_METHODS = ("RK45", "DOP853", "Radau", "BDF", "LSODA")


class ScipyStepper(Stepper):
    """One of scipy's OdeSolver classes behind the Stepper contract."""

    def __init__(self, system, y0, method: str, rtol: float = DEFAULT_RTOL, atol=None, **_):
        super().__init__(system, y0)
        rtol, atol = check_rtol(rtol), check_atol(atol)
        # Lazy: scipy.integrate costs ~0.25 s to import, which an FMU pays at instantiation.
        import scipy.integrate
        cls = getattr(scipy.integrate, method)      # the public OdeSolver classes
        kw = {"jac": system.jacobian} if method in ("Radau", "BDF", "LSODA") else {}
        self.solver = cls(self._rhs, 0.0, np.array(y0, float), 1.0, rtol=rtol,
                          atol=rtol * 1e-3 if atol is None else atol, **kw)

    def _rhs(self, a, y):
        return self.sys.rhs(np.array([a]), np.asarray(y)[None])[0]

    # the counters are scipy's (Stepper.__init__ sets them to 0: ignored)
    nfev, njev, nlu = (property(lambda self, n=n: getattr(self.solver, n, 0),
                                lambda self, value: None) for n in ("nfev", "njev", "nlu"))

    def get_state(self) -> dict:
        # scipy's solver holds the system in its closures, so the deep copy copies the system
        # too: a saved state of a scipy run is for this process only
        return copy.deepcopy({"solver": self.solver, "a": self.a, "y": self.y,
                              "nsteps": self.nsteps})

    def step(self) -> Step:
        s = self.solver
        a0, y0 = s.t, s.y.copy()
        msg = s.step()
        if s.status == "failed":
            raise ArithmeticError(f"scipy {type(s).__name__} failed at a = {a0:.6g}: {msg}")
        self.nsteps += 1
        self.a, self.y = s.t, s.y.copy()
        return Step(a0, s.t, y0, self.y, dense=s.dense_output(),
                    end=self.sys.point(s.t, self.y))
