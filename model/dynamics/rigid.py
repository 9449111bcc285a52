"""The rigid cone's motion and wetted radius in closed form (docs/physics.md (M31)-(M33)),
for the rigid and quasi-static models.

With b = 0 the Wagner condition (M8) is a = 4 z / pi (z the depth since contact) and the load
is p = B / sqrt(a^2 - r^2) + v' (2/pi) sqrt(a^2 - r^2), B = (2/pi) a a' v, a' = 4 v / pi, so
that F = 2 pi a B + m_a v' (M12).
* constant speed: z = t - t_c;
* prescribed speed: z = Z(t) - Z(t_c);
* free drop: the momentum of body and water grows by the weight only,
  (mu + m_a(a)) v = mu (v_c + G T), T = t - t_c; with dz/dt = v and dz = (pi/4) da this
  integrates to v_c T + G T^2 / 2 = (pi/4)(a + a^4 / (3 mu)) =: Phi(a) (M31), so T(a) is
  explicit and a(t) is the root of a quartic; then
  v' = (mu G - 4 a^2 a' v) / (mu + m_a) (M32). After t*, (mu + 4/3) v' = mu G.
"""

from __future__ import annotations

import math

import numpy as np

from . import loads
from .motion import depth_root

__all__ = ["rigid_motion", "rigid_contact_end"]


def _free_wetted_radius(phi, mu):
    """a in [0, 1] with a + a^4 / (3 mu) = 4 phi / pi (increasing in a), by Newton's method
    from the bracketing guess, vectorised."""
    target = 4.0 * phi / math.pi
    a = np.minimum(target, 1.0)
    for _ in range(60):
        g = a + a**4 / (3 * mu) - target
        a_new = np.clip(a - g / (1 + 4 * a**3 / (3 * mu)), 0.0, 1.0)
        if np.all(np.abs(a_new - a) <= 1e-16 * np.maximum(a, 1e-300)):
            a = a_new
            break
        a = a_new
    return a


def rigid_motion(motion, tau):
    """The rigid cone at the times tau (dimensionless, >= t_contact): a, a', v, v', z and B
    (a dict of arrays); a = 1, a' = 0, B = 0 once fully wetted."""
    tau = np.asarray(tau, dtype=float)
    kind = motion.kind
    T = tau - motion.t_contact
    if kind == "constant":
        v, vdot, z = np.ones_like(T), np.zeros_like(T), T
        a = loads.rigid_wetted_radius(z)
    elif kind == "prescribed":
        v, vdot, _, Z = motion.speed(tau)
        z = Z - float(motion.speed(motion.t_contact)[3])
        a = np.minimum(4.0 * z / math.pi, 1.0)
    else:
        mu, G, vc = motion.mu, motion.G, motion.v_contact
        phi = vc * T + G * T**2 / 2
        a = _free_wetted_radius(phi, mu)
        T_star = _free_time(1.0, mu, G, vc)
        ma = loads.added_mass(a)
        v = mu * (vc + G * T) / (mu + ma)
        impact = T < T_star
        adot = 4.0 * v / math.pi
        vdot = np.where(impact, (mu * G - 4 * a**2 * adot * v) / (mu + ma), 0.0)
        # after t*: uniform acceleration of body and full added mass
        v1 = mu * (vc + G * T_star) / (mu + float(loads.added_mass(1.0)))
        tail = T - T_star
        acc1 = mu * G / (mu + float(loads.added_mass(1.0)))
        v = np.where(impact, v, v1 + acc1 * tail)
        vdot = np.where(impact, vdot, acc1)
        z_star = math.pi / 4
        z = np.where(impact, math.pi / 4 * a, z_star + v1 * tail + acc1 * tail**2 / 2)
    impact = a < 1.0
    adot = np.where(impact, 4.0 * v / math.pi, 0.0)
    B = np.where(impact, loads.singular_coefficient(a, adot, v), 0.0)
    return {"a": a, "adot": adot, "v": v, "vdot": vdot, "z": z, "B": B}


def _free_time(a, mu, G, vc):
    """T(a) of the rigid free drop (M31)."""
    phi = math.pi / 4 * (a + a**4 / (3 * mu))
    if G == 0:
        return phi / vc
    return (-vc + math.sqrt(vc * vc + 2 * G * phi)) / G


def rigid_contact_end(motion) -> float:
    """t* of the rigid cone (a reaches 1)."""
    if motion.kind == "constant":
        return motion.t_contact + math.pi / 4
    if motion.kind == "free":
        return motion.t_contact + _free_time(1.0, motion.mu, motion.G, motion.v_contact)
    Zc = float(motion.speed(motion.t_contact)[3])
    target = Zc + math.pi / 4
    lo, hi = motion.t_contact, motion.t_contact + 1.0
    while float(motion.speed(hi)[3]) < target:
        lo, hi = hi, hi + (hi - lo) * 2
        if hi > 1e6:
            raise ArithmeticError("the prescribed motion never wets the whole cone")
    return depth_root(lambda t: float(motion.speed(t)[3]), target, lo, hi)
