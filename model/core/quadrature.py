"""Quadrature and piecewise-Chebyshev interpolation shared by the tables.

The plate modes behave like r^2 log r at r = 0, so every rule here is composite with panels
refined geometrically towards 0; away from 0 the panels are short enough (lambda_N * width of
a few units) for a fixed-order rule to reach rounding level on the N-th mode.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import chebyshev as _cheb
from numpy.polynomial import legendre as _leg

__all__ = ["graded_breaks", "gauss_panels", "ChebyshevPanels", "gauss_legendre"]


def gauss_legendre(n: int):
    """Nodes and weights of the n-point Gauss-Legendre rule on [-1, 1]."""
    return _leg.leggauss(n)


def graded_breaks(width: float, levels: int = 10, ratio: float = 0.25,
                  end: float = 1.0) -> np.ndarray:
    """Panel break points on [0, end]: uniform panels of about `width`, and `levels` panels
    shrinking geometrically by `ratio` towards 0 inside the first one (for the log at 0)."""
    n_uniform = max(1, int(np.ceil(end / width)))
    uniform = np.linspace(0.0, end, n_uniform + 1)
    first = uniform[1]
    graded = first * ratio ** np.arange(levels, 0, -1)
    return np.concatenate([[0.0], graded, uniform[1:]])


def gauss_panels(breaks: np.ndarray, order: int):
    """Composite Gauss-Legendre rule: nodes and weights over the panels given by `breaks`."""
    s, w = gauss_legendre(order)
    lo, hi = breaks[:-1, None], breaks[1:, None]
    half = 0.5 * (hi - lo)
    nodes = lo + half * (s + 1.0)
    weights = half * w
    return nodes.ravel(), weights.ravel()


class ChebyshevPanels:
    """Piecewise Chebyshev interpolants of many functions on one set of panels.

    `values` has shape (n_panels, order + 1, *shape): samples at `nodes(order)` of each panel.
    Evaluation anywhere in [breaks[0], breaks[-1]] costs one panel look-up and one small
    matrix product, so it suits the right-hand side of an ODE.
    """

    def __init__(self, breaks: np.ndarray, coef: np.ndarray):
        self.breaks = np.asarray(breaks, dtype=float)
        self.coef = np.asarray(coef, dtype=float)   # (n_panels, order+1, ...)
        self.order = self.coef.shape[1] - 1

    @staticmethod
    def reference_nodes(order: int) -> np.ndarray:
        """Chebyshev points of the first kind on [-1, 1] (no node on a panel edge)."""
        k = np.arange(order + 1)
        return np.cos(np.pi * (k + 0.5) / (order + 1))[::-1]

    @classmethod
    def panel_nodes(cls, breaks: np.ndarray, order: int) -> np.ndarray:
        """Sample points, shape (n_panels, order + 1)."""
        t = cls.reference_nodes(order)
        lo, hi = breaks[:-1, None], breaks[1:, None]
        return lo + 0.5 * (hi - lo) * (t + 1.0)

    @classmethod
    def from_values(cls, breaks: np.ndarray, values: np.ndarray) -> "ChebyshevPanels":
        order = values.shape[1] - 1
        t = cls.reference_nodes(order)
        # Coefficients by solving with the Vandermonde matrix: exact interpolation at the nodes.
        vander_inv = np.linalg.inv(_cheb.chebvander(t, order))
        coef = np.einsum("kj,pj...->pk...", vander_inv, values)
        return cls(breaks, coef)

    def locate(self, x):
        """Panel index and local coordinate in [-1, 1] of each point x."""
        x = np.asarray(x, dtype=float)
        j = np.clip(np.searchsorted(self.breaks, x, side="right") - 1, 0, len(self.breaks) - 2)
        lo, hi = self.breaks[j], self.breaks[j + 1]
        t = (2.0 * x - lo - hi) / (hi - lo)
        return j, t

    def basis(self, t):
        """Chebyshev polynomials T_0..T_order at t in [-1, 1], shape (*t.shape, order + 1).

        T_k(t) = cos(k arccos t): one vectorised call, several times faster than the
        recurrence of chebvander on the solver's hot path."""
        # np.minimum/np.maximum: np.clip's Python wrapper costs more than the arithmetic here
        theta = np.arccos(np.minimum(np.maximum(np.asarray(t, dtype=float), -1.0), 1.0))
        return np.cos(theta[..., None] * self._k)

    @property
    def _k(self):
        k = self.__dict__.get("_k_cache")
        if k is None:
            k = self.__dict__["_k_cache"] = np.arange(self.order + 1, dtype=float)
        return k

    def __call__(self, x):
        """Interpolated values, shape (*x.shape, *function_shape)."""
        x = np.asarray(x, dtype=float)
        j, t = self.locate(x.reshape(-1))
        out = self._eval(j, self.basis(t))
        return out.reshape(x.shape + out.shape[1:])

    def _eval(self, j, basis):
        coef = self.coef[j]                      # (*x.shape, order+1, *fshape)
        fshape = self.coef.shape[2:]
        b = basis.reshape(basis.shape + (1,) * len(fshape))
        return (b * coef).sum(axis=basis.ndim - 1)
