"""Issue 17 with the ELASTIC cone: the explicit exchange when the cone is the draft's model.

The rigid-cone analysis (m07) assumes that the cone's force answers an acceleration of its
input with the added mass m_a = 4 rho a^3 / 3. The elastic cone does not: at fixed state,
    dF/dv' = m_a + 2 pi f.M^-1 e             (M39)
(from (M12) and (M13)), and the water is reached through the shell, so on time scales short
against the wet periods the body feels almost none of m_a. Printed first for cases 1 and 2.

Then a co-simulation toy: the cone slave integrates the prescribed-speed equations of the
draft (momentum form in t, N = 12, case 1) over each communication step with its input V
extrapolated linearly from its last two values; the body is a rigid mass M; Jacobi exchange.
The cone outputs F, m_added = m_a(a), acc (the slope of its input), F_body = F + dP_e/dt
(the force on the whole rigid body, see (M40)) and P_rest = 2 pi f.b' + P_e (the momentum that
is neither the body's nor m_a V). Schemes (g = 0):
  plain  M V' = -F_body held;  corr1 (M + m_added) V' = -(F_body - m_added acc) held;
  mom    (M + m_added) V = M V0 - P_rest, both extrapolated linearly to the step's end.
Reference: the monolithic free drop (form B of common.py, same N).
"""

import math

import numpy as np
from scipy.integrate import solve_ivp

from common import Cone, FormB, Setup, table

PI = math.pi

print("instantaneous response of the elastic cone's force to the body's acceleration (N = 20):")
rows = []
for name, cone in (("case 1", Cone.case1()), ("case 2, V=12", Cone.case2())):
    s = Setup(cone, 20)
    for a in (0.3, 0.6, 0.9, 1.0):
        Q, dQ, S, f, M, e, ma, c = s.at(a)
        u = np.linalg.solve(M, e)
        mF = ma + 2 * PI * f @ u
        mb = mF - 2 * PI / s.gamma * s.P @ u
        rows.append((name, a, f"{ma:.5f}", f"{mF:.2e}", f"{mF / ma:.1e}", f"{mb:+.5f}",
                     f"{PI / s.gamma:.5f}"))
print(table(rows, ["case", "a", "m_a", "dF/dv'", "ratio", "d(F+P_e')/dv'", "M_s"]))
print("(masses in rho R^3; d(F + P_e')/dv' ~ -M_s sum 2 P_n^2: the frame is pushed by the shell"
      " only through its\n elastic forces; with more modes dF/dv' -> 0)")

cone = Cone.case1()
N = 12
MA_R = 4 / 3


class ConeSlave:
    """The prescribed-speed cone of the draft, advanced one communication step at a time."""

    def __init__(self, s: Setup):
        self.s = s
        self.fb = FormB(s)
        self.y = np.zeros(2 * N + 1)
        self.y[N:2 * N] = -1.0 * s.P            # contact at v = 1 with b = b' = 0   (M25)

    def rhs(self, t, y, V0c, slope, t0):
        s = self.s
        b, p, z = y[:N], y[N:2 * N], y[2 * N]
        v = V0c + slope * (t - t0)
        a = self.fb.wetted(b, z)
        Q, dQ, S, f, M, e, ma, c = s.at(a)
        bd = np.linalg.solve(M, p + v * e)
        return np.concatenate([bd, -s.Ka @ b, [v]])

    def step(self, t0, h, V0c, slope):
        sol = solve_ivp(self.rhs, (t0, t0 + h), self.y, method="DOP853", rtol=1e-10,
                        atol=1e-13, args=(V0c, slope, t0))
        self.y = sol.y[:, -1]
        return self.outputs(V0c + slope * h, slope)

    def outputs(self, v, vd):
        s = self.s
        b, p, z = self.y[:N], self.y[N:2 * N], self.y[2 * N]
        a = self.fb.wetted(b, z)
        Q, dQ, S, f, M, e, ma, c = s.at(a)
        bd = np.linalg.solve(M, p + v * e)
        adot = (v - Q @ bd) / (0.25 * PI + dQ @ b) if a < 1 else 0.0
        B = 2 / PI * a * adot * (v - Q @ bd)
        rb = -s.Ka @ b + s.gamma * adot * (2 * a * a / PI) * Q * (v - Q @ bd)
        bdd = np.linalg.solve(M, rb + vd * e)
        F = 2 * PI * (a * B + f @ bdd) + ma * vd
        Pe_dot = -2 * PI / s.gamma * (s.P @ bdd)
        Pe = -2 * PI / s.gamma * (s.P @ bd)
        u = np.linalg.solve(M, e)
        m_inst = ma + 2 * PI * (f @ u) - 2 * PI / s.gamma * (s.P @ u)     # d F_body / d acc
        return dict(F=F, Fb=F + Pe_dot, ma=ma, acc=vd, P_rest=2 * PI * (f @ bd) + Pe,
                    m_inst=m_inst)


def cosim(mu, h, scheme, t_end=3.0):
    s = Setup(cone, N)
    slave = ConeSlave(s)
    n = int(round(t_end / h))
    v = 1.0
    Vp = Vi = 1.0
    out = slave.outputs(1.0, 0.0)
    old = out
    hist = []
    for k in range(n):
        t = k * h
        Vp, Vi = Vi, v
        inp, old_in = out, old
        slope = (Vi - Vp) / h if k else 0.0
        new = slave.step(t, h, Vi, slope)
        if scheme == "plain":
            v_new = v - h * inp["Fb"] / mu
        elif scheme == "plainF":                 # the pressure force only: no P_e
            v_new = v - h * inp["F"] / mu
        elif scheme == "corr1":
            v_new = v - h * (inp["Fb"] - inp["ma"] * inp["acc"]) / (mu + inp["ma"])
        elif scheme == "corr_inst":              # correction with the instantaneous mass
            mi = inp["m_inst"]
            v_new = v - h * (inp["Fb"] - mi * inp["acc"]) / (mu + mi)
        elif scheme == "mom":
            ma_e = 2 * inp["ma"] - old_in["ma"] if k else inp["ma"]
            Pr_e = 2 * inp["P_rest"] - old_in["P_rest"] if k else inp["P_rest"]
            v_new = (mu - Pr_e) / (mu + ma_e)
        old, out, v = inp, new, v_new
        if not math.isfinite(v) or abs(v) > 20:
            return None
        hist.append((t + h, v))
    return hist


ref_cache = {}


def reference(mu, times):
    key = (mu, len(times))
    if key not in ref_cache:
        s = Setup(cone, N, mass=mu * cone.rho * cone.R**3, g=0.0)
        out, _ = FormB(s).run(times[-1] + 1e-9, times, rtol=1e-10, atol=1e-12)
        ref_cache[key] = np.array([o["v"] for o in out])
    return ref_cache[key]


SCHEMES = ("plain", "plainF", "corr1", "corr_inst", "mom")
print(f"\nco-simulation of the elastic cone (case 1, N = {N}) with a rigid body, Jacobi exchange,"
      f" 0 < t < 1.5 T_sc;\nmax |V - V_ref| / V0 at t = 0.3, 0.6, 0.9, 1.2, 1.5 ('div': diverged;"
      f" M_s/m_a(R) = {(PI / cone.gamma) / MA_R:.4f}).\nplain: F_body = F + P_e' held;"
      " plainF: F held (no P_e);\ncorr1: (M + m_added) V' = -(F_body - m_added acc), m_added ="
      " 4 rho a^3/3;\n"
      "corr_inst: the same with the instantaneous mass dF_body/dacc in place of m_added; mom: see"
      " docstring")
T_CHK = np.array([0.3, 0.6, 0.9, 1.2, 1.5])
for ratio in (0.1, 2.0):
    mu = ratio * MA_R
    ref = reference(mu, T_CHK)
    rows = []
    for h in (0.01, 0.003, 0.001):
        r = [f"{h:g}"]
        for sch in SCHEMES:
            hist = cosim(mu, h, sch, t_end=1.5)
            if hist is None:
                r.append("div")
                continue
            tt = np.array([x[0] for x in hist])
            vv = np.interp(T_CHK, tt, np.array([x[1] for x in hist]))
            r.append(f"{np.abs(vv - ref).max():.1e}")
        rows.append(tuple(r))
    print(f"\nM/m_a(R) = {ratio} (M = {mu * cone.rho * cone.R**3:.4g} kg); reference V/V0 at those"
          f" times: {np.array2string(ref, precision=5)}")
    print(table(rows, ["h/T_sc", *SCHEMES]))
