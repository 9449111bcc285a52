"""An independent check of the coupled elastic dynamics and of the loads (issue 15, Build 1-2).

Everything the reference needs is derived here from the paper's equations (section 3), not
from the code; the project is used only for its tables of inputs - `model.get_tables(N, nu)`:
lambda_n, psi_n, Q_n(a), Q'_n(a), S(a), f(a), T - and `model.Cone` for alpha, gamma, delta and
the SI scales. The solver side is used only through `model.simulate` and its Result fields, so
the file survives a refactor of the modules. The derivations are written out in
docs/validation_independent.md; in short (paper's scales, K = D + delta T, M(a) = I + gamma S(a)):

Impact stage, integrated in time t (the code integrates in the wetted radius a):
    q = M(a) b' + gamma f(a)                                              (3.9)
    b' = M(a)^-1 (q - gamma f(a)),  q' = -K b / alpha                     (3.19)
    a = (4/pi) (t - b.Q(a))                                               (3.20)
and (3.20) differentiated in t: a' = (4/pi)(1 - Q.b' - Q'.b a'), i.e.
    a' = (1 - Q.b') / (pi/4 + Q'.b)                                       (3.37)
with the event a = 1 giving t*. (3.20) itself is then checked along the solution.

Penetration stage (3.21)-(3.22): a = 1, g = q - gamma f(1) continuous at t*, and
    b' = M(1)^-1 g,  g' = -K b / alpha,
integrated in time too (not by the wet-mode formula), so the matching at t* is checked
independently of the code's wet modes.

Second derivative (3.35): differentiate M(a) b' = q - gamma f(a) in t, with
S'(a) = (2/pi) a^2 Q Q^T (3.38b) and f'(a) = -(2/pi) a^2 Q (3.36):
    M b'' = -K b / alpha + gamma a' (2/pi) a^2 Q (1 - Q.b')   (a' = 0 for t > t*).

Pressure: p = -phi_t with phi = phi_0 + sum b'_n phi_n (3.6), phi_0 = -(2/pi) sqrt(a^2 - r^2)
(3.14b), phi_n = (2/pi) int_0^sqrt(a^2-r^2) Q_n(sqrt(r^2 + s^2)) ds (3.13) and
d phi_n / da = (2/pi) a Q_n(a) / sqrt(a^2 - r^2):
    p = B / sqrt(a^2 - r^2) - sum b''_n phi_n(r),  B = (2/pi) a a' (1 - Q.b')    (3.39)-(3.40)
and (3.41): p = B / sqrt(a^2 - r^2) + sum p~_n psi_n(r), p~_n = p_n - a B Q_n(a) (3.42),
p_n = (b''_n + (K b)_n / alpha) / gamma (3.34).

Force: F = 2 pi int_0^a p r dr. int_0^a r dr / sqrt(a^2 - r^2) = a, and swapping the order of
integration in (3.13), int_0^a phi_n r dr = (2/pi) int_0^a xi^2 Q_n(xi) dxi = -f_n(a) by (3.36)
and f(0) = 0, so F = 2 pi (a B + b''.f(a)) (scale rho V^2 R^2 / sin(beta), NOTES erratum 1).

Impulse: phi = 0 at the contact line r = a, so F = -2 pi int_0^a phi_t r dr = dP/dt with
    P(t) = -2 pi int_0^a phi r dr = (4/3) a^3 + 2 pi b'.f(a),
the impulse of the fluid on the shell, -rho int phi dS over the wetted disc (the fluid's
downward momentum in the flat-disc model); P(0) = 0 and P is continuous at t* (a, b, q are).
So int_0^t F dt = P(t), which needs no b''.

Tolerances (TOL below): each is the largest disagreement measured over the six cases times 10,
rounded up to 1, 2 or 5 x 10^k; the measured values are in the comments next to them and, per
case, in docs/validation_independent.md. Mutations of the code's physics (a factor 1.05 in
(3.37) or (3.35), C'(t*) without M, the force x 1.01) change b or F by 6e-4 to 0.7 of their
maxima in these cases, far above these tolerances; the table is in the same document.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import model

# ------------------------------------------------------------------------------- cases
CASES = {
    # paper case 1 (Scolan): impulsive, T_im/T1w = 0.559
    "case1": (lambda: model.Cone.case1(), 8),
    # paper case 2 at 12 m/s: dynamic, T_im/T1w = 1.132
    "case2_V12": (lambda: model.Cone.case2(V=12.0), 8),
    # paper case 2 at 6 m/s: quasi-static, T_im/T1w = 2.264
    "case2_V6": (lambda: model.Cone.case2(V=6.0), 8),
    # not in the paper: aluminium, 4 deg, nu = 0.33, sea water; T_im/T1w = 0.264, large b;
    # close to Wagner breakdown: pi/4 + Q'.b falls to 0.85 % of pi/4 at t = 0.926, a' ~ 20
    "alu_4deg": (lambda: model.Cone(h=4e-3, beta=math.radians(4.0), V=5.0, R=0.5, E=7e10,
                                    rho_s=2700.0, nu=0.33, rho=1025.0), 8),
    # not in the paper: aluminium, 15 deg, alpha ~ 1; T_im/T1w = 4.52 (quasi-static)
    "alu_15deg": (lambda: model.Cone(h=6e-3, beta=math.radians(15.0), V=4.0, R=0.6, E=7e10,
                                     rho_s=2700.0, nu=0.33, rho=1025.0), 8),
    # case 2 at 12 m/s with the paper's N = 20 (T_im/T1w = 1.131 at N = 20, NOTES)
    "case2_V12_N20": (lambda: model.Cone.case2(V=12.0), 20),
}
T_END = 3.0                 # end time in units of T_sc (simulate's default t_end)
REF_RTOL = 1e-12            # the reference (DOP853)
REF_ATOL = 1e-14
CODE_RTOL = 1e-11           # model.simulate
N_GRID = 151                # comparison times on [0, T_END]
PANEL_PHASE = 2.0           # impulse: omega_max x (Gauss panel width) on [0, t*], [t*, T_END]
A_PANELS = 50               # impulse: more panel ends at equally spaced a on [0, 1]
GAUSS = 10                  # Gauss points per panel
FD_PHASE = 0.03             # finite differences: omega_max x step


# --------------------------------------------------------------------------- reference
class Reference:
    """The impact and penetration stages integrated in time from (3.19), (3.37), (3.22)."""

    def __init__(self, cone: model.Cone, n_modes: int):
        self.cone, self.N = cone, n_modes
        tables = model.get_tables(n_modes, cone.nu)
        self.hydro = tables.hydro
        self.psi = tables.modes.psi
        self.alpha, self.gamma, self.delta = cone.alpha, cone.gamma, cone.delta
        self.K = np.diag(tables.modes.lam**4) + self.delta * tables.T
        N, eye = n_modes, np.eye(n_modes)
        al, ga = self.alpha, self.gamma

        def impact(t, y):
            # the last step may probe a slightly above 1: the tables' last panel extends
            # smoothly there, and the event then locates a = 1 on the dense output
            b, q, a = y[:N], y[N:2 * N], y[2 * N]
            Q, dQ, S, f = (x[0] for x in self.hydro.at(np.array([a])))
            bdot = np.linalg.solve(eye + ga * S, q - ga * f)
            adot = (1.0 - Q @ bdot) / (math.pi / 4 + dQ @ b)
            return np.concatenate([bdot, -self.K @ b / al, [adot]])

        def wetted(t, y):
            return y[2 * N] - 1.0
        wetted.terminal, wetted.direction = True, 1

        s1 = solve_ivp(impact, (0.0, 10.0), np.zeros(2 * N + 1), method="DOP853",
                       rtol=REF_RTOL, atol=REF_ATOL, events=wetted, dense_output=True)
        assert s1.status == 1, "the reference did not reach a = 1"
        self.t_star = float(s1.t_events[0][0])
        y_star = s1.y_events[0][0]
        self.f1 = self.hydro.f1
        self.M1 = eye + ga * self.hydro.S1
        self.M1inv = np.linalg.inv(self.M1)
        A = np.block([[np.zeros((N, N)), self.M1inv], [-self.K / al, np.zeros((N, N))]])
        g_star = y_star[N:2 * N] - ga * self.f1                    # (3.22): g = q - gamma f(1)
        s2 = solve_ivp(lambda t, y: A @ y, (self.t_star, T_END), np.r_[y_star[:N], g_star],
                       method="DOP853", rtol=REF_RTOL, atol=REF_ATOL, dense_output=True)
        assert s2.status == 0
        self.s1, self.s2 = s1, s2
        # the highest (dry) angular frequency: an upper bound for every mode, wet or dry
        self.omega_max = math.sqrt(np.linalg.eigvalsh(self.K).max() / al)

    # ---- states and loads at times t (array), paper's scales
    def impact_state(self, t):
        """(b, q, a) on [0, t*] from the dense output."""
        y = self.s1.sol(np.clip(t, 0.0, self.t_star))
        N = self.N
        return y[:N].T, y[N:2 * N].T, y[2 * N]

    def state(self, t):
        """dict of a, adot, b, bdot, bddot, B, F, P, stage at the times t (t* belongs to the
        impact stage)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        N, al, ga = self.N, self.alpha, self.gamma
        one = t <= self.t_star
        b1, q1, a1 = self.impact_state(t)
        a1 = np.minimum(a1, 1.0)                                   # a(t*) = 1 to rounding
        Q, dQ, S, f = self.hydro.at(a1)
        M = np.eye(N) + ga * S
        bdot1 = np.linalg.solve(M, (q1 - ga * f)[..., None])[..., 0]
        QB = 1.0 - np.einsum("kn,kn->k", Q, bdot1)
        adot1 = QB / (math.pi / 4 + np.einsum("kn,kn->k", dQ, b1))
        rhs = -b1 @ self.K.T / al + (ga * adot1 * (2 / math.pi) * a1**2 * QB)[:, None] * Q
        bddot1 = np.linalg.solve(M, rhs[..., None])[..., 0]
        B1 = (2 / math.pi) * a1 * adot1 * QB

        z = self.s2.sol(np.clip(t, self.t_star, T_END))
        b2, g2 = z[:N].T, z[N:].T
        bdot2 = g2 @ self.M1inv.T
        bddot2 = (-b2 @ self.K.T / al) @ self.M1inv.T

        pick = lambda x1, x2: np.where(one.reshape((-1,) + (1,) * (np.ndim(x1) - 1)), x1, x2)
        a = pick(a1, np.ones_like(a1))
        fa = pick(f, np.broadcast_to(self.f1, f.shape))
        out = dict(a=a, adot=pick(adot1, 0.0 * adot1), b=pick(b1, b2), bdot=pick(bdot1, bdot2),
                   bddot=pick(bddot1, bddot2), B=pick(B1, 0.0 * B1), Q=pick(Q, self.hydro.Q(
                       np.ones_like(a1))), f=fa, stage=np.where(one, 1, 2))
        out["F"] = 2 * math.pi * (out["a"] * out["B"]
                                  + np.einsum("kn,kn->k", out["bddot"], fa))
        out["P"] = (4 / 3) * a**3 + 2 * math.pi * np.einsum("kn,kn->k", out["bdot"], fa)
        out["t"] = t
        return out

    def wagner_residual(self, t):
        """a - (4/pi) (t - b.Q(a)) on [0, t*]: (3.20), which the integration does not impose."""
        b, _, a = self.impact_state(t)
        Q = self.hydro.Q(np.minimum(a, 1.0))
        return a - (4 / math.pi) * (t - np.einsum("kn,kn->k", b, Q))

    def bdot_of(self, t):
        """b'(t) from the dense output alone (for finite differences of b'')."""
        st = self.state(t)
        return st["bdot"]

    # ---- potentials and pressure
    def phi_moments(self, a, n_theta=40, n_s=40):
        """int_0^a phi_n(r, 0, a) r dr, n = 1..N, by quadrature of (3.13): phi_n(r) =
        (2/pi) int_0^sqrt(a^2-r^2) Q_n(sqrt(r^2+s^2)) ds, and r = a sin(theta) in the outer
        integral, which removes the sqrt(a^2 - r^2) behaviour at the contact line."""
        x, w = np.polynomial.legendre.leggauss(n_theta)
        th, wth = math.pi / 4 * (x + 1), math.pi / 4 * w
        u, wu = np.polynomial.legendre.leggauss(n_s)
        r = a * np.sin(th)
        smax = a * np.cos(th)
        s = 0.5 * smax[:, None] * (u + 1.0)
        xi = np.minimum(np.sqrt(r[:, None] ** 2 + s**2), 1.0)
        Q = self.hydro.Q(xi)                                        # (theta, s, N)
        phi = (2 / math.pi) * 0.5 * smax[:, None] * np.einsum("s,tsn->tn", wu, Q)
        return a * a * np.einsum("t,tn->n", wth * np.sin(th) * np.cos(th), phi)

    def improved_pressure(self, st, r):
        """(3.41) at radii r (paper's scales) for each time of the state dict st, shape (K, R);
        0 on the dry part of the impact stage."""
        a, B = st["a"], st["B"]
        p_n = (st["bddot"] + st["b"] @ self.K.T / self.alpha) / self.gamma    # (3.34)
        p_t = p_n - (a * B)[:, None] * st["Q"]                                # (3.42)
        inside = r[None, :] < a[:, None]
        gap = np.sqrt(np.where(inside, a[:, None] ** 2 - r[None, :] ** 2, 1.0))
        sing = np.where(inside & (st["stage"][:, None] == 1), B[:, None] / gap, 0.0)
        p = sing + p_t @ self.psi(r)
        return np.where((st["stage"][:, None] == 1) & ~inside, 0.0, p)


@functools.lru_cache(maxsize=None)
def reference(case: str) -> Reference:
    make, n = CASES[case]
    return Reference(make(), n)


def impulse_grid(ref: Reference):
    """Composite Gauss nodes and weights on [0, t*] and [t*, T_END], and the panel ends."""
    x, w = np.polynomial.legendre.leggauss(GAUSS)
    n1 = math.ceil(ref.omega_max * ref.t_star / PANEL_PHASE)
    n2 = math.ceil(ref.omega_max * (T_END - ref.t_star) / PANEL_PHASE)
    # where a' is large (pi/4 + Q'.b small, alu_4deg near t = 0.925) F has a narrow peak:
    # also put panel ends at the times of equally spaced a (t(a) from the dense output)
    t_fine = np.linspace(0.0, ref.t_star, 20001)
    a_fine = ref.impact_state(t_fine)[2]
    t_of_a = np.interp(np.linspace(0.0, 1.0, A_PANELS + 1), a_fine, t_fine)
    impact = np.unique(np.r_[np.linspace(0.0, ref.t_star, n1 + 1), t_of_a[1:-1]])
    ends = np.r_[impact, np.linspace(ref.t_star, T_END, n2 + 1)[1:]]
    lo, hi = ends[:-1], ends[1:]
    nodes = (0.5 * (hi - lo)[:, None] * (x + 1) + lo[:, None])
    weights = 0.5 * (hi - lo)[:, None] * w
    return ends, nodes, weights


@functools.lru_cache(maxsize=None)
def run(case: str):
    """The code's result on the comparison grid, the impulse nodes and the panel ends, in
    the paper's scales: dict of index arrays and the converted fields."""
    ref = reference(case)
    cone = ref.cone
    grid = np.linspace(0.0, T_END, N_GRID)
    ends, nodes, weights = impulse_grid(ref)
    t_all = np.r_[grid, ends, nodes.ravel()]
    order = np.argsort(t_all, kind="stable")
    t_sorted = t_all[order]
    res = model.simulate(cone, n_modes=ref.N, t_eval=t_sorted * cone.T_sc, rtol=CODE_RTOL)
    back = np.empty_like(order)
    back[order] = np.arange(len(order))                  # position of t_all[i] in t_sorted
    i_grid = back[:N_GRID]
    i_ends = back[N_GRID:N_GRID + len(ends)]
    i_nodes = back[N_GRID + len(ends):].reshape(nodes.shape)
    fields = dict(t=res.t / cone.T_sc, a=res.a / cone.R, adot=res.adot * cone.T_sc / cone.R,
                  b=res.b / cone.w_scale, bdot=res.bdot / cone.V, F=res.F / cone.F_scale,
                  F_series=res.F_series / cone.F_scale, stage=res.stage)
    return dict(res=res, fields=fields, grid=i_grid, ends=i_ends, nodes=i_nodes,
                weights=weights, t_ends=ends, t_nodes=nodes, t_grid=grid)


def code_P(f, idx, hydro):
    """P = (4/3) a^3 + 2 pi b'.f(a) from the code's a and b' (no b'')."""
    a = np.minimum(f["a"][idx], 1.0)
    fa = hydro.at(a)[3]
    return (4 / 3) * a**3 + 2 * math.pi * np.einsum("kn,kn->k", f["bdot"][idx], fa)


def rel(x, y, scale=None):
    """max |x - y| / max |y| (or / scale)."""
    x, y = np.asarray(x), np.asarray(y)
    s = np.abs(y).max() if scale is None else scale
    return float(np.abs(x - y).max() / s)


def away_from(t, t_star, gap=1e-9):
    """mask of times not within `gap` of t* (where F jumps and the stage flips)."""
    return np.abs(t - t_star) > gap


# ------------------------------------------------------------------------ tolerances
# Measured: the largest value over the six cases (code at rtol 1e-11, reference DOP853 at
# rtol 1e-12; per case in docs/validation_independent.md). Tolerance: 10x the measured value,
# rounded up to 1, 2 or 5 x 10^k.
TOL = {
    "wagner": 5e-11,       # |a - (4/pi)(t - b.Q(a))| along the reference: measured 4.8e-12
    "a_star": 1e-14,       # |a(t*) - 1|: measured 2.2e-16 (the event's root is to ~4 eps in t)
    "t_star": 1e-10,       # |t*_code - t*_ref| / t*_ref: measured 7.6e-12
    "stage": 0.5,          # number of grid times with a different stage: measured 0
    "a": 2e-11,            # max |a_code - a_ref|: measured 1.1e-12
    "b": 1e-10,            # max |b_code - b_ref| / max |b_ref|: measured 8.3e-12
    "bdot": 2e-9,          # same for b': measured 1.1e-10
    "adot": 5e-10,         # max |a'_code - a'_ref| / max |a'_ref|: measured 4.0e-11
    "F": 2e-10,            # max |F_code - F_ref| / max |F_ref|: measured 2.0e-11
    "bddot_fd": 1e-7,      # (3.35) against 5-point differences of b': measured 8.2e-9
    "phi_moment": 1e-10,   # int phi_n r dr + f_n(a), (3.13) by quadrature: measured 8.9e-12
    "dPdt": 5e-9,          # dP/dt by differences against F_ref / max|F|: measured 2.7e-10
    "F_pressure": 2e-10,   # F_code against (3.39) integrated / max|F|: measured 1.9e-11
    "p_improved": 5e-8,    # res.pressure against (3.41), / max_r |p| per time: measured 2.3e-9
    "F_series": 5e-10,     # res.F_series against (3.41) integrated: measured 2.7e-11
    "impulse": 1e-10,      # int F_code dt against P(code's a, b') / max|P|: measured 5.7e-12
    "P_ref": 1e-10,        # P(code's a, b') against P(reference): measured 5.5e-12
}
# The input tables against the identities the derivation uses (N = 8 and 20), relative to
# max |.|: measured dQ_fd 5.3e-10, dS_fd 1.1e-10, df_fd 1.3e-10 (limited by the rounding of
# the differences, ~1e-16 / 1e-6), Q_quad 5.5e-12, dQ_quad 7.8e-13; 10x, rounded up.
TOL_TABLES = {"dQ_fd": 1e-8, "dS_fd": 2e-9, "df_fd": 2e-9, "Q_quad": 1e-10, "dQ_quad": 1e-11}
# Not a tolerance on the code: the gap between the exact force and the series (3.41)/(3.44)
# integrated, which is truncation (NOTES) and shrinks with N: measured 0.060 at N = 8
# (alu_4deg; 0.019-0.028 for the paper's cases), 0.0061 at N = 20. Bound: 1.7x measured.
SERIES_TRUNCATION = {8: 0.1, 20: 0.01}
# The code at its default rtol (1e-9) against the reference, on the 1e-6 target:
# measured a 2.8e-10, b 6.6e-10 (relative to max |b|); tolerance 10x measured, rounded up.
TOL_DEFAULT = {"a_default": 5e-9, "b_default": 1e-8}

# ---------------------------------------------------------------- measured errors
# Each function returns the measured disagreements of one case (dict name -> value); the tests
# below compare them with TOL. docs/validation_independent.md lists them per case.

def measure_wagner(case):
    ref = reference(case)
    t = np.linspace(0.0, ref.t_star, 400)
    return {"wagner": float(np.abs(ref.wagner_residual(t)).max()),
            "a_star": abs(float(ref.impact_state(np.array([ref.t_star]))[2][0]) - 1.0)}


def measure_trajectory(case):
    ref, r = reference(case), run(case)
    f, i = r["fields"], r["grid"]
    st = ref.state(r["t_grid"])
    ok = away_from(r["t_grid"], ref.t_star)
    return {"t_star": abs(r["res"].t_star / ref.cone.T_sc - ref.t_star) / ref.t_star,
            "stage": float(np.sum(f["stage"][i][ok] != st["stage"][ok])),
            "a": float(np.abs(f["a"][i] - st["a"]).max()),
            "b": rel(f["b"][i], st["b"]),
            "bdot": rel(f["bdot"][i], st["bdot"]),
            "adot": rel(f["adot"][i], st["adot"]),
            "F": rel(f["F"][i][ok], st["F"][ok], np.abs(st["F"]).max())}


def measure_bddot_fd(case):
    ref = reference(case)
    t = np.r_[np.linspace(0.05, 0.95, 12) * ref.t_star,
              ref.t_star + np.linspace(0.05, 0.95, 12) * (T_END - ref.t_star)]
    h = FD_PHASE / ref.omega_max
    d = (ref.bdot_of(t - 2 * h) - 8 * ref.bdot_of(t - h) + 8 * ref.bdot_of(t + h)
         - ref.bdot_of(t + 2 * h)) / (12 * h)
    return {"bddot_fd": rel(d, ref.state(t)["bddot"])}


def measure_momentum_derivation(case):
    ref = reference(case)
    m_err = 0.0
    for a in (0.1, 0.37, 0.8, 0.999, 1.0):
        m = ref.phi_moments(a)
        f = ref.hydro.at(np.array([a]))[3][0]
        m_err = max(m_err, rel(m, -f))
    t = np.r_[np.linspace(0.05, 0.95, 10) * ref.t_star,
              ref.t_star + np.linspace(0.05, 0.95, 10) * (T_END - ref.t_star)]
    h = FD_PHASE / ref.omega_max
    P = lambda s: ref.state(s)["P"]
    dP = (P(t - 2 * h) - 8 * P(t - h) + 8 * P(t + h) - P(t + 2 * h)) / (12 * h)
    F = ref.state(t)["F"]
    return {"phi_moment": m_err, "dPdt": rel(dP, F, np.abs(F).max())}


def measure_pressure_force(case):
    ref, r = reference(case), run(case)
    f, i = r["fields"], r["grid"]
    keep = np.flatnonzero(away_from(r["t_grid"], ref.t_star) & (r["t_grid"] > 0))
    keep = keep[np.linspace(0, len(keep) - 1, 24).astype(int)]
    st = ref.state(r["t_grid"][keep])
    F_p = np.array([2 * math.pi * (a * B - bdd @ ref.phi_moments(a))
                    for a, B, bdd in zip(st["a"], st["B"], st["bddot"], strict=True)])
    return {"F_pressure": rel(f["F"][i][keep], F_p, np.abs(F_p).max())}


def measure_improved_pressure(case):
    ref, r = reference(case), run(case)
    cone, res, f, i = ref.cone, r["res"], r["fields"], r["grid"]
    keep = np.flatnonzero(away_from(r["t_grid"], ref.t_star) & (r["t_grid"] > 0))
    st = ref.state(r["t_grid"][keep])
    rr = np.linspace(0.0, 1.0, 41)[:-1] + 0.0125               # no r on a contact line
    p_code = res.pressure(rr * cone.R)[i][keep] / cone.p_scale
    p_ref = ref.improved_pressure(st, rr)
    scale = np.abs(p_ref).max(axis=1, keepdims=True)
    err_p = float((np.abs(p_code - p_ref) / scale).max())
    # (3.41) integrated: 2 pi (a B + int_0^a sum p~_n psi_n r dr), the smooth part by Gauss
    x, w = np.polynomial.legendre.leggauss(60)
    F_s = np.empty(len(keep))
    for k in range(len(keep)):
        a, B = st["a"][k], st["B"][k]
        one = {key: v[k:k + 1] for key, v in st.items()}
        rq, wq = 0.5 * a * (x + 1), 0.5 * a * w
        smooth = ref.improved_pressure(one, rq)[0]
        if st["stage"][k] == 1:
            smooth = smooth - B / np.sqrt(a * a - rq**2)
        F_s[k] = 2 * math.pi * (a * B + (wq * rq) @ smooth)
    return {"p_improved": err_p,
            "F_series": rel(f["F_series"][i][keep], F_s, np.abs(F_s).max()),
            "series_gap": rel(F_s, st["F"], np.abs(st["F"]).max())}


def measure_impulse(case):
    ref, r = reference(case), run(case)
    f = r["fields"]
    F_nodes = f["F"][r["nodes"]]
    impulse = np.r_[0.0, np.cumsum((F_nodes * r["weights"]).sum(axis=1))]
    P = code_P(f, r["ends"], ref.hydro)
    return {"impulse": rel(impulse, P, np.abs(P).max()),
            "P_ref": rel(P, ref.state(r["t_ends"])["P"])}


def measure_default_rtol(case):
    """a, b of model.simulate at its default tolerance on the comparison grid."""
    ref = reference(case)
    grid = np.linspace(0.0, T_END, N_GRID)
    cone = ref.cone
    res = model.simulate(cone, n_modes=ref.N, t_eval=grid * cone.T_sc)
    st = ref.state(grid)
    return {"a_default": float(np.abs(res.a / cone.R - st["a"]).max()),
            "b_default": rel(res.b / cone.w_scale, st["b"])}



def measure_tables(n_modes):
    """The identities the derivation uses, on the input tables: Q' = dQ/da, (3.38b)
    S' = (2/pi) a^2 Q Q^T and (3.36) f' = -(2/pi) a^2 Q (central differences, step 1e-6), and
    Q, Q' against (3.13), (3.38a) by Gauss quadrature of psi_n, psi'_n over theta."""
    tables = model.get_tables(n_modes)
    h = tables.hydro
    a = np.linspace(0.05, 0.99, 40)
    Q, dQ, S, f = h.at(a)
    eps = 1e-6
    Qp, _, Sp, fp = h.at(a + eps)
    Qm, _, Sm, fm = h.at(a - eps)
    dS = (2 / math.pi) * a[:, None, None] ** 2 * Q[:, :, None] * Q[:, None, :]
    df = -(2 / math.pi) * a[:, None] ** 2 * Q
    x, w = np.polynomial.legendre.leggauss(200)
    th, wt = math.pi / 4 * (x + 1), math.pi / 4 * w
    arg = a[:, None] * np.sin(th)[None, :]
    Qq = np.einsum("nat,t->an", tables.modes.psi(arg), wt * np.sin(th))
    dQq = np.einsum("nat,t->an", tables.modes.psi(arg, 1), wt * np.sin(th) ** 2)
    return {"dQ_fd": rel((Qp - Qm) / (2 * eps), dQ), "dS_fd": rel((Sp - Sm) / (2 * eps), dS),
            "df_fd": rel((fp - fm) / (2 * eps), df), "Q_quad": rel(Qq, Q),
            "dQ_quad": rel(dQq, dQ)}


CASE_IDS = list(CASES)
MEASURES = (measure_wagner, measure_trajectory, measure_bddot_fd, measure_momentum_derivation,
            measure_pressure_force, measure_improved_pressure, measure_impulse,
            measure_default_rtol)


def check(measured: dict, tol: dict, unchecked=()):
    """Every measured value below its tolerance; a value without one is an error, unless it
    is named in `unchecked`."""
    missing = set(measured) - set(tol) - set(unchecked)
    assert not missing, f"no tolerance for {sorted(missing)}"
    bad = {k: (v, tol[k]) for k, v in measured.items() if k in tol and not v < tol[k]}
    assert not bad, f"measured (value, tolerance) above tolerance: {bad}"


# ----------------------------------------------------------------------------- tests
@pytest.mark.parametrize("n_modes", [8, 20])
def test_tables_obey_the_identities_used(n_modes):
    """The reference takes Q, Q', S, f from the project's tables; check that they satisfy
    what the derivation assumes of them: Q' is the derivative of Q, S' = (2/pi) a^2 Q Q^T,
    f' = -(2/pi) a^2 Q, and Q, Q' are (3.13), (3.38a) of the modes psi_n."""
    check(measure_tables(n_modes), TOL_TABLES)


@pytest.mark.parametrize("case", CASE_IDS)
def test_reference_keeps_wagner_condition(case):
    """The reference integrates (3.37) in t and never imposes (3.20): (3.20) must hold along
    it, and the event a = 1 must land on a = 1."""
    check(measure_wagner(case), TOL)


@pytest.mark.parametrize("case", CASE_IDS)
def test_trajectory_and_force_match_reference(case):
    """t*, stage, a(t), b(t), b'(t), a'(t) and F(t) of model.simulate against the reference
    at 151 times on [0, 3 T_sc], both stages; F_ref = 2 pi (a B + b''.f(a)), b'' by (3.35)."""
    check(measure_trajectory(case), TOL)


@pytest.mark.parametrize("case", CASE_IDS)
def test_default_tolerance_meets_target(case):
    """The same comparison of a and b at simulate's default rtol (the issue's 1e-6 target)."""
    check(measure_default_rtol(case), TOL_DEFAULT)


@pytest.mark.parametrize("case", CASE_IDS)
def test_bddot_against_finite_differences(case):
    """b'' of (3.35) (and M(1) b'' = -K b / alpha after t*) against a 5-point central
    difference of b'(t) = M(a)^-1 (q - gamma f(a)) from the dense output, 24 times in both
    stages; step 0.03 / omega_max, so (omega h)^4 / 30 ~ 3e-8 and the dense output's error
    over h stays below 1e-7."""
    check(measure_bddot_fd(case), TOL)


@pytest.mark.parametrize("case", ["case1", "alu_4deg", "case2_V12_N20"])
def test_momentum_derivation(case):
    """The two facts the impulse test rests on, checked numerically before use:
    int_0^a phi_n r dr = -f_n(a) with phi_n by quadrature of (3.13) (a = 0.1 ... 1), and
    dP/dt = F_ref along the reference (5-point differences, 20 times in both stages)."""
    check(measure_momentum_derivation(case), TOL)


@pytest.mark.parametrize("case", CASE_IDS)
def test_force_against_integrated_pressure(case):
    """res.F against 2 pi int_0^a p r dr with p from (3.39) (singular term in closed form,
    phi_n by quadrature of (3.13), r = a sin(theta) over the disc), at 24 times in both
    stages."""
    check(measure_pressure_force(case), TOL)


@pytest.mark.parametrize("case", CASE_IDS)
def test_improved_pressure_and_series_force(case):
    """res.pressure(r, 'improved') against (3.41) pointwise (40 radii, all grid times), and
    res.F_series against (3.41) integrated by Gauss quadrature over the wetted disc; the
    series force stays within truncation of the exact force."""
    measured = measure_improved_pressure(case)
    check(measured, TOL, unchecked=("series_gap",))
    assert measured["series_gap"] < SERIES_TRUNCATION[reference(case).N], measured


@pytest.mark.parametrize("case", CASE_IDS)
def test_impulse_equals_fluid_momentum(case):
    """int_0^t res.F dt (composite Gauss, panels resolving omega_max and the peaks of a',
    t* a panel end) against P(t) = (4/3) a^3 + 2 pi b'.f(a) from the code's own a and b'
    (needs no b''), and that P against the reference's."""
    check(measure_impulse(case), TOL)
