"""The Wagner condition of the impact stage: (3.20) and its time derivative (3.37).

    t(a) = pi a / 4 + b . Q(a)                                        (3.20)
    da/dt = num / den,  num = 1 - Q(a) . db/dt,  den = pi/4 + Q'(a) . b   (3.37)

With motion the same functions give the depth z(a) (M8) and num = v - Q . b' (M9).

Each formula is written once, here, batched over leading axes (one point is a batch of one).
The compiled kernel (model/integrate/radau_kernel.c, `wagner`) mirrors `contact_speed`;
tests/test_kernel.py compares the two.

Both terms of (3.37) must stay positive while a < 1: a vanishing denominator means
a'(t) -> oo, a negative numerator a receding contact line; either way the Wagner model has
broken down (NOTES, "The Wagner condition can fail") and `WagnerBreakdown` says where.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["WagnerBreakdown", "wagner_time", "contact_speed", "holds", "breakdown"]


class WagnerBreakdown(ArithmeticError):
    """The Wagner condition (3.37) failed during the impact stage."""

    def __init__(self, message: str, a: float, t: float | None = None):
        super().__init__(message)
        self.a = a
        self.t = t


def wagner_time(a, b, Q):
    """t(a) = pi a / 4 + b . Q(a) (3.20): a (...), b and Q (..., N)."""
    # np.add.reduce: x.sum(axis=-1) to the bit without ndarray.sum's Python wrapper, which
    # costs more than the sum itself at the one time of an FMU step
    return 0.25 * math.pi * np.asarray(a) + np.add.reduce(b * Q, axis=-1)


def contact_speed(b, bdot, Q, dQ, v=1.0):
    """The numerator v - Q . b' and the denominator pi/4 + Q' . b of da/dt (3.37) (v = 1 at
    the paper's constant speed, the body's speed in its units with motion, (M9)), each of
    shape (...) for b, b', Q, Q' of shape (..., N)."""
    return v - np.add.reduce(Q * bdot, axis=-1), 0.25 * math.pi + np.add.reduce(dQ * b, axis=-1)


def holds(num, den):
    """Where (3.37) gives an advancing contact line at a finite speed (num, den > 0)."""
    return (num > 0.0) & (den > 0.0) & np.isfinite(num * den)


def breakdown(a: float, t: float, num: float, den: float) -> WagnerBreakdown:
    """The error for a failed (3.37) at (a, t), naming the term(s) that are not positive."""
    which = []
    if not num > 0.0:
        which.append(f"numerator 1 - Q.db/dt = {num:.3g}")
    if not den > 0.0:
        which.append(f"denominator pi/4 + Q'.b = {den:.3g}")
    return WagnerBreakdown(
        "Wagner condition (3.37) broke down during the impact stage at a/R = "
        f"{a:.6f}, dimensionless t = {t:.6g}: {' and '.join(which) or 'non-finite'} is not "
        "positive: the contact-line speed becomes infinite or negative (the shell is too "
        "flexible for this entry speed; with a fixed-step method, an unstable step size "
        "can do the same: try a smaller da)", a, t)
