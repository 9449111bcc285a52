"""The penetration stage (§3.2): system (3.22) with a = 1, solved exactly in wet modes.

With K = D + delta T, M = I + gamma S(1) and K B = mu M B, B^T M B = I (NOTES erratum 2, in
place of the printed (3.25), (3.29)-(3.32)):
    b(t) = B C(t),  C'' + (mu / alpha) C = 0,
    C(t*) = B^T M b(t*),   C'(t*) = B^T g(t*+0) = B^T M b'(t*),
since M b' = q - gamma f(1) = g is continuous through t* (3.21). The energy
    E = (1/2) b'^T M b' + b^T K b / (2 alpha)
is conserved exactly by this solution.

With motion (docs/physics.md (M26)-(M30)):
* a prescribed speed adds the forcing v'(t) e - gs P, e = P - gamma f(1) (M13 at a = 1; gs
  the frame's acceleration at contact, motion.BoundMotion):
  C'' + Omega^2 C = v'(t) B^T e - gs B^T P, solved exactly on each piece of v (a polynomial of
  degree <= 2 in v'): particular polynomial plus free vibration; a jump of v (an input held
  over a step) is an impulse, C' jumps by B^T e dv;
* a free drop couples b and v through the constant bordered matrix (M16): eliminating v',
  M_eff b'' + K b / alpha = s with M_eff = M - (2 pi / gamma) e e^T / (mu + 4/3) (the Schur
  complement, SPD) and s = e mu G / (mu + 4/3) - gs P: wet modes of (K, M_eff) about the
  static offset b_s = alpha K^-1 s; v and z then follow in closed form from the second row.
"""

from __future__ import annotations

import bisect
import copy
import math

import numpy as np
from scipy import linalg

from ..core.wetdry import modal_basis
from . import loads

__all__ = ["Penetration", "FreeDropPenetration", "PrescribedPenetration", "penetration"]


def _B_times3(B, C, Cdot, Cddot):
    """B @ x for each row x of three (K, N) arrays of modal amplitudes (C, C', C''), in one
    batch of matrix-vector products, one per time: a time's values then do not depend on
    the other times evaluated with it."""
    K = len(C)
    X = np.matmul(B, np.concatenate((C, Cdot, Cddot))[..., None])[..., 0]
    return X[:K], X[K:2 * K], X[2 * K:]


class Penetration:
    """Constant speed: the paper's penetration stage (v = 1)."""

    def __init__(self, tables, alpha, gamma, delta, t_star, b_star, bdot_star, z_star=None):
        basis = modal_basis(tables, delta, gamma)
        self.B, self.M, self.K = basis.B, basis.M, basis.K
        self.Omega = np.sqrt(basis.mu / alpha)        # dimensionless angular frequencies
        self.alpha = alpha
        self.t_star = float(t_star)
        self.z_star = self.t_star if z_star is None else float(z_star)
        self.C0 = self.B.T @ (self.M @ b_star)
        self.Cdot0 = self.B.T @ (self.M @ bdot_star)
        self._free_vibration()

    def _free_vibration(self):
        # the constant factors of _modal and states, formed once (the same operations)
        self._W2, self._C0_Omega = self.Omega**2, -self.C0 * self.Omega
        self._Cdot0_Omega = self.Cdot0 / self.Omega

    def states(self, t):
        """b, b', b'' at the dimensionless times t >= t*, shape (K,) -> three (K, N)."""
        C, Cdot = self._modal((np.asarray(t, dtype=float).reshape(-1) - self.t_star)[:, None])
        b, bdot, W2_b = _B_times3(self.B, C, Cdot, self._W2 * C)
        return b, bdot, -W2_b

    def body(self, t, b=None, bdot=None, bddot=None):
        """v, v', z at the times t (K,): the constant speed. (b, b', b'' at t, from
        `states`, spare a drop's body from computing them again.)"""
        t = np.asarray(t, dtype=float).reshape(-1)
        return np.ones(len(t)), np.zeros(len(t)), self.z_star + (t - self.t_star)

    def _modal(self, tau):
        """The wet-mode amplitudes C and C' a time tau after t* (a number, or (K, 1))."""
        x = self.Omega * tau
        c, s = np.cos(x), np.sin(x)
        return self.C0 * c + self._Cdot0_Omega * s, self._C0_Omega * s + self.Cdot0 * c

    b_s = 0.0                                         # the static offset (FreeDropPenetration)

    def energy(self, b, bdot) -> float:
        db = b - self.b_s
        return 0.5 * bdot @ self.M @ bdot + db @ self.K @ db / (2 * self.alpha)

    def snapshot(self) -> "Penetration":
        """A copy for a saved state: the stage's matrices and arrays are never changed after
        it is made, so they are shared; what grows as the run goes (the segments of an input
        speed) is copied. (A deep copy of a long input run's segments cost 0.1 s.)"""
        return copy.copy(self)

    def keep_segments(self, k: int) -> bool:
        """Forget what was built from the speed's pieces k and later (a restored state whose
        pieces differ from k on); False if nothing would be left to go on from."""
        return True


def _moments(tables):
    return loads.psi_moments(tables.modes, np.array([1.0]))[0]        # P_n = int psi r dr


class FreeDropPenetration(Penetration):
    """A free drop after t*: the body and the shell's wet modes, exactly (module docstring)."""

    def __init__(self, tables, alpha, gamma, delta, t_star, b_star, bdot_star, v_star,
                 z_star, motion):
        self.alpha, self.gamma = alpha, gamma
        self.t_star, self.v_star, self.z_star = float(t_star), float(v_star), float(z_star)
        N = tables.n_modes
        M1 = np.eye(N) + gamma * tables.hydro.S1
        P = _moments(tables)
        self.e = P - gamma * tables.hydro.f1
        self.mu_a = motion.mu + float(loads.added_mass(1.0))
        self.muG = motion.mu * motion.G
        self.kappa = 2 * math.pi / gamma
        self.M = M1 - self.kappa * np.outer(self.e, self.e) / self.mu_a      # (M27)
        self.K = tables.K(delta)
        s = self.e * self.muG / self.mu_a - motion.gs * P
        self.b_s = alpha * np.linalg.solve(self.K, s)                          # static offset
        mu, self.B = linalg.eigh(self.K, self.M)
        self.Omega = np.sqrt(mu / alpha)
        self.b_star, self.bdot_star = np.array(b_star), np.array(bdot_star)
        self.C0 = self.B.T @ (self.M @ (self.b_star - self.b_s))
        self.Cdot0 = self.B.T @ (self.M @ self.bdot_star)
        self._free_vibration()

    def states(self, t):
        b, bdot, bddot = super().states(t)
        return b + self.b_s, bdot, bddot

    def body(self, t, b=None, bdot=None, bddot=None):
        """v, v', z from the body's row of (M16) integrated in closed form (M28)-(M30)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        tau = t - self.t_star
        if b is None:
            b, bdot, bddot = self.states(t)
        k, e, mu_a = self.kappa, self.e, self.mu_a
        vdot = (self.muG + k * bddot @ e) / mu_a
        v = self.v_star + (self.muG * tau + k * (bdot - self.bdot_star) @ e) / mu_a
        z = self.z_star + self.v_star * tau + self.muG * tau**2 / (2 * mu_a) + \
            k * (b - self.b_star - np.outer(tau, self.bdot_star)) @ e / mu_a
        return v, vdot, z


class PrescribedPenetration(Penetration):
    """A prescribed speed after t*: wet modes forced by v'(t) B^T e, exact on each piece of
    v (module docstring); the state at the start of each piece is kept as the solver goes."""

    def __init__(self, tables, alpha, gamma, delta, t_star, b_star, bdot_star, z_star,
                 motion):
        super().__init__(tables, alpha, gamma, delta, t_star, b_star, bdot_star, z_star)
        P = _moments(tables)
        e = P - gamma * tables.hydro.f1
        self.e_hat = self.B.T @ e
        self.s_hat = -motion.gs * (self.B.T @ P)
        self.pieces = motion.pieces
        self.Z_star = float(self.pieces.values(self.t_star)[3])
        # segments: start time, the piece it lies in, C and C' there
        i = int(self.pieces.index(self.t_star))
        self.seg_t, self.seg_piece = [self.t_star], [i]
        self.seg_C, self.seg_Cdot = [self.C0], [self.Cdot0]

    def _forcing(self, j):
        """D0, D1, D2 of v'(t_j + tau) = D0 + D1 tau + D2 tau^2 on segment j."""
        i = self.seg_piece[j]
        c0, c1, c2, c3 = self.pieces.coef[i]
        sig = self.seg_t[j] - self.pieces.breaks[i]
        d0, d1, d2 = c1, 2 * c2, 3 * c3
        return d0 + d1 * sig + d2 * sig**2, d1 + 2 * d2 * sig, d2

    def _segment(self, j, tau):
        """C, C', C'' a time tau (K, 1) into segment j."""
        W2 = self.Omega**2
        D0, D1, D2 = self._forcing(j)
        e, s = self.e_hat, self.s_hat
        Cp0 = (s + e * (D0 - 2 * D2 / W2)) / W2
        Cpd0 = e * D1 / W2
        A = self.seg_C[j] - Cp0
        Bh = (self.seg_Cdot[j] - Cpd0) / self.Omega
        c, sn = np.cos(self.Omega * tau), np.sin(self.Omega * tau)
        C = Cp0 + e * (D1 * tau + D2 * tau**2) / W2 + A * c + Bh * sn
        Cdot = e * (D1 + 2 * D2 * tau) / W2 - A * self.Omega * sn + Bh * self.Omega * c
        Cddot = -W2 * C + s + e * (D0 + D1 * tau + D2 * tau**2)
        return C, Cdot, Cddot

    def _reach(self, t_max):
        """Segments up to the one covering t_max (each piece boundary starts one, with the
        impulse C' += B^T e dv where v jumps there)."""
        p = self.pieces
        p.ensure(t_max)
        while True:
            j = len(self.seg_t) - 1
            i = self.seg_piece[j]
            if i + 1 >= len(p.breaks) - 1 or p.breaks[i + 1] > t_max:
                return
            t_next = p.breaks[i + 1]
            C, Cdot, _ = self._segment(j, np.array([[t_next - self.seg_t[j]]]))
            c = p.coef[i]
            h = t_next - p.breaks[i]
            jump = p.coef[i + 1][0] - (c[0] + h * (c[1] + h * (c[2] + h * c[3])))
            self.seg_t.append(t_next)
            self.seg_piece.append(i + 1)
            self.seg_C.append(C[0])
            self.seg_Cdot.append(Cdot[0] + self.e_hat * jump)

    def _modal_all(self, t):
        t = np.asarray(t, dtype=float).reshape(-1)
        self._reach(float(t.max()) if t.size else self.t_star)
        # bisect on the list: one segment per input interval, a whole run's worth of them
        # (np.searchsorted would copy the list into an array at every call)
        last = len(self.seg_t) - 1
        seg = np.array([min(max(bisect.bisect_right(self.seg_t, x) - 1, 0), last)
                        for x in t.tolist()], dtype=int)
        N = len(self.Omega)
        C, Cdot, Cddot = (np.empty((len(t), N)) for _ in range(3))
        for j in np.unique(seg):
            m = seg == j
            C[m], Cdot[m], Cddot[m] = self._segment(j, (t[m] - self.seg_t[j])[:, None])
        return C, Cdot, Cddot

    def states(self, t):
        return _B_times3(self.B, *self._modal_all(t))

    def snapshot(self) -> "PrescribedPenetration":
        other = copy.copy(self)
        other.seg_t, other.seg_piece = list(self.seg_t), list(self.seg_piece)
        other.seg_C, other.seg_Cdot = list(self.seg_C), list(self.seg_Cdot)
        return other

    def keep_segments(self, k: int) -> bool:
        j = bisect.bisect_left(self.seg_piece, k)      # the first segment in piece k or later
        if j == 0:
            return False
        del self.seg_t[j:], self.seg_piece[j:], self.seg_C[j:], self.seg_Cdot[j:]
        return True

    def body(self, t, b=None, bdot=None, bddot=None):
        t = np.asarray(t, dtype=float).reshape(-1)
        v, vdot, _, Z = self.pieces.values(t)
        return v, vdot, self.z_star + (Z - self.Z_star)


def penetration(tables, alpha, gamma, delta, t_star, b_star, bdot_star, v_star, z_star,
                motion) -> Penetration:
    """The penetration stage of `motion` (a BoundMotion) from the impact stage's end; its
    `inputs` are the arguments after delta."""
    kind = "constant" if motion is None else motion.kind
    if kind == "constant":
        stage = Penetration(tables, alpha, gamma, delta, t_star, b_star, bdot_star, z_star)
    elif kind == "free":
        stage = FreeDropPenetration(tables, alpha, gamma, delta, t_star, b_star, bdot_star,
                                    v_star, z_star, motion)
    else:
        stage = PrescribedPenetration(tables, alpha, gamma, delta, t_star, b_star, bdot_star,
                                      z_star, motion)
    # what it was made from: a saved solver state keeps these and builds the stage again
    stage.inputs = {"t_star": float(t_star), "b_star": np.array(b_star, dtype=float),
                    "bdot_star": np.array(bdot_star, dtype=float), "v_star": float(v_star),
                    "z_star": float(z_star)}
    return stage
