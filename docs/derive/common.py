"""Shared set-up for the derivation checks of docs/physics_motion_draft.md (issue 13).

Everything here is dimensionless in the paper's scales built on the reference speed
V0 = cone.V: lengths R (radii) and R sin(beta) (z, w), time T_sc = R sin(beta)/V0, speed V0,
force rho V0^2 R^2 / sin(beta) = rho R^3 V0 / T_sc, mass rho R^3, momentum rho R^3 V0.

Two independent formulations of the entry with motion are implemented:

* ``FormA`` (the recommended one, equations (M20)-(M24) of the draft): integration in the
  wetted radius a with the state y = (b, p, t), p = q - v P the modal momentum in the
  inertial frame; v and b' come from ONE solve with the bordered SPD matrix (M17); no
  acceleration appears in the right-hand side; z = pi a / 4 + b.Q(a) exactly (M8).
* ``FormB`` (a literal transcription of the body-frame equations, (M6), (M7), (M13)):
  integration in t with the state (b, q, z, v); a from the Wagner condition (M8) by
  root-finding at every evaluation; v' and b'' from the bordered linear system (M16).

They share only the tables of the production code (Q, Q', S, f, K, P).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from scipy import optimize

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from model import Cone  # noqa: E402
from model.dynamics.loads import psi_moments as _psi_moments  # noqa: E402
from model import get_tables  # noqa: E402

PI = math.pi


class Setup:
    """Dimensionless groups and tables of one cone and one motion.

    mass: body mass M [kg] for a free drop (None: prescribed speed v(t), given by vfun and
    vdfun in units of V0 and V0/T_sc); g [m/s^2]: gravity on the body (free drop) and on the
    shell (g_shell, default: g for a free drop, 0 for a prescribed motion, see (M5))."""

    def __init__(self, cone: Cone, n_modes: int = 20, mass: float | None = None,
                 g: float = 0.0, g_shell: float | None = None, vfun=None, vdfun=None,
                 delta: float | None = None, alpha: float | None = None):
        self.cone = cone
        self.N = n_modes
        tab = get_tables(n_modes, cone.nu)
        self.tables = tab
        self.hydro = tab.hydro
        self.alpha = cone.alpha if alpha is None else alpha
        self.gamma = cone.gamma
        self.delta = cone.delta if delta is None else delta
        self.K = tab.K(self.delta)
        self.Ka = self.K / self.alpha
        self.P = _psi_moments(tab.modes, np.array([1.0]))[0]       # int_0^1 psi_n r dr
        self.free = mass is not None
        self.mu = mass / (cone.rho * cone.R**3) if self.free else math.inf
        self.gh = g * cone.T_sc / cone.V                              # g T_sc / V0
        if g_shell is None:
            g_shell = g if self.free else 0.0
        self.gs = g_shell * cone.T_sc / cone.V
        self.vfun = vfun if vfun is not None else (lambda t: 1.0)
        self.vdfun = vdfun if vdfun is not None else (lambda t: 0.0)
        self.eye = np.eye(n_modes)

    # ------------------------------------------------------------ tables at a
    def at(self, a):
        a = min(max(a, 0.0), 1.0)
        if a == 1.0 and getattr(self, "_at1", None) is not None:
            return self._at1
        Q, dQ, S, f = self.hydro.at(a)
        M = self.eye + self.gamma * S
        e = self.P - self.gamma * f                   # modal forcing of v' (M13)
        ma = 4.0 * a**3 / 3.0                         # added mass / (rho R^3)  (M12a)
        c = 2 * PI * (f - self.P / self.gamma)        # border of (M17)
        if a == 1.0:
            self._at1 = (Q, dQ, S, f, M, e, ma, c)
        return Q, dQ, S, f, M, e, ma, c

    def bordered(self, a):
        """The (N+1) x (N+1) matrix of (M17): the kinetic-energy Hessian in (b', v)."""
        Q, dQ, S, f, M, e, ma, c = self.at(a)
        N = self.N
        A = np.empty((N + 1, N + 1))
        A[:N, :N] = 2 * PI / self.gamma * M
        A[:N, N] = A[N, :N] = c
        A[N, N] = self.mu + ma
        return A

    # --------------------------------------------------------- SI conversion
    def si(self, t=None, z=None, v=None, vdot=None, F=None, ma=None, Pe=None):
        c = self.cone
        out = {}
        if t is not None:
            out["t"] = np.asarray(t) * c.T_sc
        if z is not None:
            out["z"] = np.asarray(z) * c.R * math.sin(c.beta)
        if v is not None:
            out["V"] = np.asarray(v) * c.V
        if vdot is not None:
            out["acc"] = np.asarray(vdot) * c.V / c.T_sc
        if F is not None:
            out["F"] = np.asarray(F) * c.F_scale
        if ma is not None:
            out["m_added"] = np.asarray(ma) * c.rho * c.R**3
        if Pe is not None:
            out["P_e"] = np.asarray(Pe) * c.rho * c.R**3 * c.V
        return out


# ---------------------------------------------------------------------------------------
class FormA:
    """Impact stage in a, state y = (b, p, t) with p = q - v P; penetration stage in t,
    state (b, p, z); free drop: Pi(t) = mu v_c + mu g^ (t - t_c) (M19)."""

    def __init__(self, s: Setup, v_contact: float = 1.0, t_contact: float = 0.0):
        self.s = s
        self.vc, self.tc = v_contact, t_contact

    def p_contact(self):
        return -self.vc * self.s.P

    def Pi(self, t):
        s = self.s
        return s.mu * (self.vc + s.gh * (t - self.tc))

    def velocities(self, a, p, t):
        """(b', v) from the momenta (M21): one solve with the bordered matrix."""
        s = self.s
        if s.free:
            A = s.bordered(a)
            x = np.linalg.solve(A, np.concatenate([2 * PI / s.gamma * p, [self.Pi(t)]]))
            return x[:-1], x[-1]
        Q, dQ, S, f, M, e, ma, c = s.at(a)
        v = s.vfun(t)
        return np.linalg.solve(M, p + v * e), v

    def rhs_a(self, a, y):
        s, N = self.s, self.s.N
        b, p, t = y[:N], y[N:2 * N], y[2 * N]
        bd, v = self.velocities(a, p, t)
        Q, dQ = s.at(a)[:2]
        adot = (v - Q @ bd) / (0.25 * PI + dQ @ b)
        return np.concatenate([bd, -s.Ka @ b - s.gs * s.P, [1.0]]) / adot

    def rhs_t(self, t, y):
        """penetration stage, a = 1: state (b, p, z)."""
        s, N = self.s, self.s.N
        b, p = y[:N], y[N:2 * N]
        bd, v = self.velocities(1.0, p, t)
        return np.concatenate([bd, -s.Ka @ b - s.gs * s.P, [v]])

    def outputs(self, a, b, p, t):
        """Everything at one instant: a', B, b'', v', F (M18), z, P_e (M14)."""
        s = self.s
        Q, dQ, S, f, M, e, ma, c = s.at(a)
        bd, v = self.velocities(a, p, t)
        if a < 1.0:
            adot = (v - Q @ bd) / (0.25 * PI + dQ @ b)
            z = 0.25 * PI * a + b @ Q
        else:
            adot, z = 0.0, None
        B = 2 / PI * a * adot * (v - Q @ bd)                                   # (M11)
        rb = -s.Ka @ b - s.gs * s.P + s.gamma * adot * (2 * a * a / PI) * Q * (v - Q @ bd)
        if s.free:
            rhs = np.concatenate([2 * PI / s.gamma * rb, [s.mu * s.gh - 2 * PI * a * B]])
            x = np.linalg.solve(s.bordered(a), rhs)                              # (M16)
            bdd, vd = x[:-1], x[-1]
        else:
            vd = s.vdfun(t)
            bdd = np.linalg.solve(M, rb + vd * e)                                # (M13)
        F = 2 * PI * (a * B + f @ bdd) + ma * vd                                 # (M12)
        Pe = -2 * PI / s.gamma * (s.P @ bd)                                      # (M14)
        return dict(a=a, t=t, z=z, v=v, vdot=vd, bdot=bd, bddot=bdd, adot=adot, B=B, F=F,
                    ma=ma, Pe=Pe, Pf=ma * v + 2 * PI * (f @ bd))

    def run(self, a_out, t_pen=None, rtol=1e-12, atol=1e-14, method="DOP853"):
        """Impact stage up to a = 1 sampled at a_out, then the penetration stage sampled at
        the times t_pen (absolute, > t*). Returns a list of output dicts and t*."""
        from scipy.integrate import solve_ivp
        s, N = self.s, self.s.N
        y0 = np.zeros(2 * N + 1)
        y0[N:2 * N] = self.p_contact()        # b = b' = 0 at contact: p = -v P   (M25)
        y0[2 * N] = self.tc
        sol = solve_ivp(self.rhs_a, (0.0, 1.0), y0, method=method, rtol=rtol, atol=atol,
                        dense_output=True)
        if not sol.success:
            raise RuntimeError(sol.message)
        out = []
        for a in a_out:
            y = sol.sol(a)
            out.append(self.outputs(a, y[:N], y[N:2 * N], y[2 * N]))
        y1 = sol.y[:, -1]
        t_star = y1[2 * N]
        self.impact_sol = sol
        if t_pen is not None and len(t_pen):
            Q1 = s.at(1.0)[0]
            z_star = 0.25 * PI + y1[:N] @ Q1
            y0p = np.concatenate([y1[:2 * N], [z_star]])
            solp = solve_ivp(self.rhs_t, (t_star, max(t_pen)), y0p, method=method, rtol=rtol,
                             atol=atol, dense_output=True)
            self.pen_sol = solp
            for t in t_pen:
                y = solp.sol(t)
                o = self.outputs(1.0, y[:N], y[N:2 * N], t)
                o["z"] = y[2 * N]
                out.append(o)
        return out, t_star


# ---------------------------------------------------------------------------------------
class FormB:
    """Body-frame equations in t, state (b, q, z, v): a from the Wagner condition (M8) by
    root-finding; (b'', v') from the bordered system (M16); prescribed: v, v' given."""

    def __init__(self, s: Setup):
        self.s = s

    def wetted(self, b, z):
        s = self.s

        def g(a):
            return a - 4 / PI * (z - b @ s.hydro.Q(a))
        if z <= 0:
            return 0.0
        if g(1.0) <= 0:
            return 1.0
        return optimize.brentq(g, 0.0, 1.0, xtol=1e-15, rtol=1e-15, maxiter=200)

    def state_parts(self, t, y):
        s, N = self.s, self.s.N
        b, q, z = y[:N], y[N:2 * N], y[2 * N]
        v = y[2 * N + 1] if s.free else s.vfun(t)
        a = self.wetted(b, z)
        Q, dQ, S, f, M, e, ma, c = s.at(a)
        bd = np.linalg.solve(M, q - s.gamma * v * f)                              # (M6)
        adot = (v - Q @ bd) / (0.25 * PI + dQ @ b) if a < 1.0 else 0.0            # (M9)
        B = 2 / PI * a * adot * (v - Q @ bd)
        rb = -s.Ka @ b - s.gs * s.P + s.gamma * adot * (2 * a * a / PI) * Q * (v - Q @ bd)
        if s.free:
            rhs = np.concatenate([2 * PI / s.gamma * rb, [s.mu * s.gh - 2 * PI * a * B]])
            x = np.linalg.solve(s.bordered(a), rhs)
            bdd, vd = x[:-1], x[-1]
        else:
            vd = s.vdfun(t)
            bdd = np.linalg.solve(M, rb + vd * e)
        F = 2 * PI * (a * B + f @ bdd) + ma * vd
        return dict(a=a, t=t, z=z, v=v, vdot=vd, bdot=bd, bddot=bdd, adot=adot, B=B, F=F,
                    ma=ma, Pe=-2 * PI / s.gamma * (s.P @ bd), b=b, q=q,
                    Pf=ma * v + 2 * PI * (f @ bd))

    def rhs(self, t, y):
        s = self.s
        o = self.state_parts(t, y)
        qd = -s.Ka @ o["b"] + (o["vdot"] - s.gs) * s.P                           # (M7)
        out = [o["bdot"], qd, [o["v"]]]
        if s.free:
            out.append([o["vdot"]])
        return np.concatenate(out)

    def run(self, t_end, t_eval, rtol=1e-11, atol=1e-13, method="DOP853", max_step=np.inf):
        from scipy.integrate import solve_ivp
        s, N = self.s, self.s.N
        y0 = np.zeros(2 * N + 1 + (1 if s.free else 0))
        if s.free:
            y0[-1] = 1.0
        # the impact stage ends where a reaches 1: an event, then the same equations at a = 1
        Q1 = s.hydro.Q(1.0)

        def full(t, y):
            return 4 / PI * (y[2 * N] - y[:N] @ Q1) - 1.0
        full.terminal = True
        full.direction = 1
        sol1 = solve_ivp(self.rhs, (0.0, t_end), y0, method=method, rtol=rtol, atol=atol,
                         dense_output=True, events=full, max_step=max_step)
        t_star = sol1.t_events[0][0] if len(sol1.t_events[0]) else None
        sols = [(0.0, sol1.t[-1], sol1)]
        if t_star is not None and t_star < t_end:
            sol2 = solve_ivp(self.rhs, (t_star, t_end), sol1.y[:, -1], method=method,
                             rtol=rtol, atol=atol, dense_output=True, max_step=max_step)
            sols.append((t_star, t_end, sol2))
        out = []
        for t in t_eval:
            for t0, t1, so in sols:
                if t0 <= t <= t1:
                    out.append(self.state_parts(t, so.sol(t)))
                    break
        self.sols = sols
        return out, t_star


def table(rows, header):
    """Plain text table for the printed results."""
    w = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    line = "  ".join(str(h).rjust(w[i]) for i, h in enumerate(header))
    body = ["  ".join(str(r[i]).rjust(w[i]) for i in range(len(header))) for r in rows]
    return "\n".join([line, *body])
