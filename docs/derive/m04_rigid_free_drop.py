"""Rigid cone in free drop: closed forms (M29)-(M33) against integrations of Newton's law.

Dimensional, SI. With the code's convention a = R a~ (wetted length along the generator,
the paper's flat disc of radius a), a rigid cone has a = 4 z / (pi sin beta) (M29) and
m_a = 4 rho a^3 / 3 = k z^3, k = 256 rho / (3 pi^3 sin^3 beta) (M29). The fluid momentum is
m_a V, F = d(m_a V)/dt, so with g: (M + m_a(z)) V = M (V0 + g t) (M30), hence
    M z + k z^4 / 4 = M (V0 t + g t^2 / 2)                                  (M31)
until a = R (z_R = pi R sin(beta) / 4), then m_a = m_a(R) = 4 rho R^3 / 3 constant.
With g = 0: F = -M dV/dt = 3 k M^3 V0^2 z^2 / (M + k z^3)^3 (M32), largest where
m_a = 2M/7, i.e. z_p = (2M/(7k))^(1/3), V_p = 7 V0 / 9, F_p = (343/243) k V0^2 z_p^2 (M33),
provided 2M/7 < m_a(R) (else the peak is at a = R).

Checks: (1) sympy: the maximum of z^2/(M + k z^3)^3 and F_p; (2) the closed form against
solve_ivp of M V' = M g - F with F = m_a' V + m_a V' (Newton's law with m_a(z));
(3) the modal model of the draft (common.FormA) with a very stiff shell (alpha = 1e-9,
N = 2) reproduces the closed form: the free-drop system (M17)-(M24) has the right rigid limit.
"""

import math

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from common import Cone, FormA, Setup, table

# ---------------------------------------------------------------------- (1) sympy
z, k, M, V0 = sp.symbols("z k M V0", positive=True)
Fz = 3 * k * M**3 * V0**2 * z**2 / (M + k * z**3)**3
crit = sp.solve(sp.Eq(sp.diff(Fz, z), 0), z)
zp = [c for c in crit if c.is_positive][0]
print("sympy: dF/dz = 0 at z_p =", sp.simplify(zp), "; k z_p^3 / M =",
      sp.simplify(k * zp**3 / M), "(m_a = 2M/7)")
print("       F(z_p) / (k V0^2 z_p^2) =", sp.simplify(Fz.subs(z, zp) / (k * V0**2 * zp**2)),
      "; V(z_p)/V0 =", sp.simplify(M / (M + k * zp**3)))
Vz = M * V0 / (M + k * z**3)
print("       -M dV/dt with dz/dt = V equals (M32):",
      sp.simplify(-M * sp.diff(Vz, z) * Vz - Fz) == 0)
tz = (z + k * z**4 / (4 * M)) / V0
print("       dt/dz of (M31) equals 1/V:", sp.simplify(sp.diff(tz, z) - 1 / Vz) == 0)

# ---------------------------------------------------------------------- closed form
cone = Cone.case1()
Mb = 5.0
rho, R, beta = cone.rho, cone.R, cone.beta
kk = 256 * rho / (3 * math.pi**3 * math.sin(beta)**3)
zR = math.pi * R * math.sin(beta) / 4
maR = 4 * rho * R**3 / 3
print(f"\ncase 1, M = {Mb} kg, V0 = {cone.V} m/s: k = {kk:.6e} kg/m^3, z_R = {zR:.6e} m, "
      f"m_a(R) = {maR:.6f} kg = k z_R^3 = {kk * zR**3:.6f} kg")


def closed(t, g):
    """z, V, F, a at time t [s] from (M30)-(M31) (impact stage) and their continuation."""
    rhs = Mb * (cone.V * t + 0.5 * g * t * t)
    tR_eq = lambda tt: Mb * (cone.V * tt + 0.5 * g * tt * tt) - (Mb * zR + kk * zR**4 / 4)  # noqa
    tR = brentq(tR_eq, 0.0, 1.0, xtol=1e-16)
    if t <= tR:
        zz = brentq(lambda x: Mb * x + kk * x**4 / 4 - rhs, 0.0, 2 * zR, xtol=1e-18)
        V = Mb * (cone.V + g * t) / (Mb + kk * zz**3)
        madot = 3 * kk * zz**2 * V
        acc = (Mb * g - madot * V) / (Mb + kk * zz**3)
    else:
        # (M + m_a(R)) V = M (V0 + g t): z by integration of V from t_R
        V = Mb * (cone.V + g * t) / (Mb + maR)
        zz = zR + Mb * (cone.V * (t - tR) + 0.5 * g * (t * t - tR * tR)) / (Mb + maR)
        acc = Mb * g / (Mb + maR)
    F = Mb * g - Mb * acc
    return dict(z=zz, V=V, F=F, acc=acc, a=min(4 * zz / (math.pi * math.sin(beta)), R), tR=tR)


def newton(g, t_eval):
    """Newton's law M V' = M g - F, F = m_a' V + m_a V' with m_a = k z^3 (z < z_R)."""
    def rhs(t, y):
        zz, V = y
        if zz < zR:
            ma, madot = kk * zz**3, 3 * kk * zz**2 * V
        else:
            ma, madot = maR, 0.0
        return [V, (Mb * g - madot * V) / (Mb + ma)]
    ev = lambda t, y: y[0] - zR           # noqa: E731
    ev.terminal = False
    sol = solve_ivp(rhs, (0, t_eval[-1]), [0.0, cone.V], method="DOP853", rtol=1e-13,
                    atol=1e-16, dense_output=True, events=ev)
    out = []
    for t in t_eval:
        zz, V = sol.sol(t)
        ma, madot = (kk * zz**3, 3 * kk * zz**2 * V) if zz < zR else (maR, 0.0)
        acc = (Mb * g - madot * V) / (Mb + ma)
        out.append(dict(z=zz, V=V, acc=acc, F=Mb * g - Mb * acc))
    return out, sol.t_events[0][0]


for g in (0.0, 9.81):
    tR = closed(0.0, g)["tR"]
    t_eval = np.array([0.25, 0.5, 0.75, 0.9, 0.99, 1.5, 3.0]) * tR
    num, tR_num = newton(g, t_eval)
    rows = []
    worst = 0.0
    for t, n in zip(t_eval, num, strict=True):
        c = closed(t, g)
        err = max(abs(c["z"] - n["z"]) / zR, abs(c["V"] - n["V"]) / cone.V,
                  abs(c["F"] - n["F"]) / max(abs(c["F"]), 1.0))
        worst = max(worst, err)
        rows.append((f"{t * 1e3:.6f}", f"{c['a'] / R:.6f}", f"{c['z'] * 1e3:.9f}",
                     f"{c['V']:.9f}", f"{c['acc']:.6f}", f"{c['F']:.6f}", f"{err:.1e}"))
    print(f"\ng = {g}: t_R (a = R) closed form {tR * 1e3:.9f} ms, Newton event "
          f"{tR_num * 1e3:.9f} ms; rigid constant-speed pi R sin(beta)/(4 V0) = "
          f"{cone.T_impact * 1e3:.9f} ms")
    print(table(rows, ["t [ms]", "a/R", "z [mm]", "V [m/s]", "acc [m/s2]", "F [N]",
                       "max rel diff"]))
    print(f"closed form vs Newton's law with m_a(z): largest relative difference {worst:.1e}")

# peak deceleration, g = 0
zp_n = (2 * Mb / (7 * kk)) ** (1 / 3)
tp = (zp_n + kk * zp_n**4 / (4 * Mb)) / cone.V
Fp = 343 / 243 * kk * cone.V**2 * zp_n**2
ap = 4 * zp_n / (math.pi * math.sin(beta))
print(f"\npeak (g = 0): m_a = 2M/7 = {2 * Mb / 7:.6f} kg < m_a(R) = {maR:.6f} kg, so inside the "
      f"impact stage;\n  z_p = {zp_n * 1e3:.9f} mm, a_p/R = {ap / R:.9f}, t_p = {tp * 1e3:.9f} ms, "
      f"V_p = 7 V0/9 = {7 * cone.V / 9:.9f} m/s,\n  F_p = {Fp:.6f} N, acc_p = {-Fp / Mb:.6f} m/s2 "
      f"({-Fp / Mb / 9.81:.2f} g)")
ts = np.linspace(0.5, 1.0, 20001) * tR
Fs = [closed(t, 0.0)["F"] for t in ts[::50]]
i = int(np.argmax(Fs))
print(f"  scan of the closed form: max F = {Fs[i]:.6f} N at t = {ts[::50][i] * 1e3:.6f} ms")
F_const = 16 * rho * cone.V**2 * R**2 / (math.pi * math.sin(beta))
print(f"  V after the impact stage (g = 0): M V0 / (M + m_a(R)) = "
      f"{Mb * cone.V / (Mb + maR):.9f} m/s; constant-speed rigid force at a = R: {F_const:.3f} N")

# ---------------------------------------------------------------------- (3) modal rigid limit
print("\nmodal free-drop system (draft (M17)-(M24)), g = 9.81, N = 2, with an ever stiffer shell:"
      "\nin the impact stage the deviation from the rigid closed form must fall like alpha (~ 1/E)")
tR_d = closed(0.0, 9.81)["tR"] / cone.T_sc
for alpha in (1e-3, 1e-4, 1e-5):
    s = Setup(cone, 2, mass=Mb, g=9.81, alpha=alpha)
    A = FormA(s)
    a_out = np.array([0.25, 0.5, 0.75, 0.99])
    pen = np.array([1.5, 3.0]) * tR_d if alpha == 1e-4 else None
    out, tstar = A.run(a_out, t_pen=pen, rtol=1e-11, atol=1e-14)
    rows = []
    worst = 0.0
    for o in out:
        si = s.si(t=o["t"], v=o["v"], F=o["F"])
        c = closed(float(si["t"]), 9.81)
        dV = abs(float(si["V"]) - c["V"]) / cone.V
        dF = abs(float(si["F"]) - c["F"]) / 16456.5
        if o["a"] < 1:
            worst = max(worst, dV, dF)
        rows.append((f"{float(si['t']) * 1e3:.6f}", f"{o['a']:.4f}", f"{float(si['V']):.9f}",
                     f"{c['V']:.9f}", f"{float(si['F']):.4f}", f"{c['F']:.4f}", f"{dV:.1e}",
                     f"{dF:.1e}"))
    print(f"alpha = {alpha:g}: t* modal {tstar * cone.T_sc * 1e3:.9f} ms (closed "
          f"{tR_d * cone.T_sc * 1e3:.9f} ms); largest impact-stage deviation {worst:.2e} "
          "(dV/V0, dF/F_p)")
    if pen is not None:
        print(table(rows, ["t [ms]", "a", "V modal", "V closed", "F modal [N]", "F closed [N]",
                           "dV/V0", "dF/F_p"]))
        print("(penetration stage: F oscillates at the wet frequencies with an amplitude set by the"
              " force drop at t*,\n independent of the stiffness: compare V, not F, there; use"
              " model='rigid' for the closed-form test)")
