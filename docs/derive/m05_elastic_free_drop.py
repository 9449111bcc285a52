"""Elastic free drop with the draft's equations (form A of common.py), checked against:

1. the production code (model.simulate, constant speed) in the limits PrescribedSpeed(V0)
   and FreeDrop(mass = 1e12 kg, g = 0) (M35);
2. the closed-form penetration stage of the free body (M27): wet modes of M_free;
3. convergence in N (8, 12, 20);
4. dropping P_e from the body equation (what it changes).
Case 1, M = 5 kg, g = 9.81 m/s^2 unless said otherwise.
"""

import math

import numpy as np
from scipy import linalg

from common import Cone, FormA, FormB, Setup, table
from model import simulate

cone = Cone.case1()
Mb = 5.0

# ------------------------------------------------------------------ 1. constant-speed limit
print("=" * 78)
print("1. limits that must reproduce the paper's constant-speed model (model.simulate, N = 20)")
print("=" * 78)
a_out = np.array([0.1, 0.3, 0.6, 0.9, 0.99])
for label, s in (("PrescribedSpeed(V0)", Setup(cone, 20)),
                 ("FreeDrop(1e12 kg, g=0)", Setup(cone, 20, mass=1e12, g=0.0))):
    A = FormA(s)
    out, tstar = A.run(a_out, t_pen=np.array([1.2, 2.0, 2.9]))
    t_si = np.array([o["t"] for o in out]) * cone.T_sc
    res = simulate(cone, n_modes=20, t_eval=t_si, rtol=1e-12)
    rows = []
    worst = 0.0
    for i, o in enumerate(out):
        F = o["F"] * cone.F_scale
        b = None
        da = abs(o["a"] * cone.R - res.a[i]) / cone.R
        dF = abs(F - res.F[i]) / np.abs(res.F).max()
        y = A.impact_sol.sol(o["a"]) if o["a"] < 1 else A.pen_sol.sol(o["t"])
        b = y[:20] * cone.w_scale
        db = np.abs(b - res.b[i]).max() / np.abs(res.b).max()
        worst = max(worst, da, dF, db)
        rows.append((f"{t_si[i] * 1e3:.6f}", f"{o['a']:.4f}", f"{F:.6f}", f"{res.F[i]:.6f}",
                     f"{da:.1e}", f"{dF:.1e}", f"{db:.1e}", f"{o['v']:.12f}"))
    print(f"\n{label}: t* = {tstar * cone.T_sc * 1e3:.9f} ms (production "
          f"{res.t_star * 1e3:.9f} ms)")
    print(table(rows, ["t [ms]", "a/R", "F draft [N]", "F model [N]", "da/R", "dF/Fmax",
                       "db/bmax", "v/V0"]))
    print(f"largest relative difference {worst:.1e}")

# ------------------------------------------------------------------ 2. elastic free drop
print()
print("=" * 78)
print(f"2. elastic free drop, case 1, M = {Mb} kg, g = 9.81 (SI)")
print("=" * 78)
runs = {}
for N in (8, 12, 20):
    s = Setup(cone, N, mass=Mb, g=9.81)
    A = FormA(s)
    t_pen = np.array([1.2, 1.6, 2.0, 2.5, 3.0])
    out, tstar = A.run(a_out, t_pen=t_pen)
    runs[N] = (s, A, out, tstar)
s, A, out, tstar = runs[20]
rows = []
for o in out:
    si = s.si(t=o["t"], z=o["z"], v=o["v"], vdot=o["vdot"], F=o["F"], ma=o["ma"], Pe=o["Pe"])
    rows.append((f"{float(si['t']) * 1e3:.5f}", f"{o['a']:.3f}", f"{float(si['z']) * 1e3:.5f}",
                 f"{float(si['V']):.6f}", f"{float(si['acc']):.2f}", f"{float(si['F']):.3f}",
                 f"{float(si['m_added']):.5f}", f"{float(si['P_e']):.5f}",
                 f"{float(si['P_e']) / (Mb * float(si['V'])):.2e}"))
print(f"N = 20: t* = {tstar * cone.T_sc * 1e3:.6f} ms (rigid free drop 1.445323 ms)")
print(table(rows, ["t [ms]", "a/R", "z [mm]", "V [m/s]", "acc [m/s2]", "F [N]", "m_added",
                   "P_e [kg m/s]", "P_e/(M V)"]))

print("\nconvergence in N (relative to N = 20: impact stage at fixed a, penetration at fixed t):")
rows = []
for i, o20 in enumerate(runs[20][2]):
    r = [f"{o20['a']:.2f}" if o20["a"] < 1 else f"t={o20['t']:.1f}"]
    for N in (8, 12):
        o = runs[N][2][i]
        r += [f"{abs(o['v'] - o20['v']) / o20['v']:.1e}",
              f"{abs(o['F'] - o20['F']) / abs(runs[20][2][3]['F']):.1e}"]
    rows.append(tuple(r))
print(table(rows, ["a or t", "dV N=8", "dF N=8", "dV N=12", "dF N=12"]))
print("(dF relative to the force at a = 0.9)")

# largest |P_e| over a fine sampling of the run
fine_a = np.linspace(0.01, 0.999, 200)
fine_t = np.linspace(tstar + 1e-3, 3.0, 400)
fine, _ = A.run(fine_a, t_pen=fine_t)
Pe = np.array([o["Pe"] for o in fine]) * cone.rho * cone.R**3 * cone.V
Vv = np.array([o["v"] for o in fine]) * cone.V
Pf = np.array([o["Pf"] for o in fine]) * cone.rho * cone.R**3 * cone.V
print(f"\nmax |P_e| = {np.abs(Pe).max():.5f} kg m/s over 0 < t < 3 T_sc; M V0 = {Mb * cone.V:.3f}"
      f" kg m/s: max |P_e|/(M V0) = {np.abs(Pe).max() / (Mb * cone.V):.2e}, "
      f"max |P_e|/(M V) = {np.abs(Pe / (Mb * Vv)).max():.2e}")
Ms = cone.rho_s * cone.h * math.pi * cone.R**2
print(f"shell mass M_s = rho_s h pi R^2 = {Ms:.5f} kg; "
      f"max |P_e| / (M_s V0) = {np.abs(Pe).max() / (Ms * cone.V):.3f}")
print(f"max |fluid momentum P_f| = {np.abs(Pf).max():.4f} kg m/s (its elastic part 2 pi f.b' is"
      " the large one)")

# ------------------------------------------------------------------ 3. penetration closed form
print()
print("=" * 78)
print("3. penetration stage of the free body in closed form (M27) against the integration")
print("=" * 78)
y1 = A.impact_sol.y[:, -1]
N = 20
b_s, p_s = y1[:N], y1[N:2 * N]
Q, dQ, S, f, M, e, ma, c = s.at(1.0)
mt = s.mu + ma
Mfree = M - 2 * math.pi / s.gamma * np.outer(e, e) / mt                          # (M17c)
Pi_s = A.Pi(tstar)
bd_s = np.linalg.solve(Mfree, p_s + e * Pi_s / mt)
mu_w, Bw = linalg.eigh(s.K, Mfree)                       # K B = mu M_free B, B^T M_free B = I
Om = np.sqrt(mu_w / s.alpha)
force = -s.gs * s.P + e * s.mu * s.gh / mt                                     # (M27)
b_st = s.alpha * np.linalg.solve(s.K, force)
C0 = Bw.T @ Mfree @ (b_s - b_st)
Cd0 = Bw.T @ Mfree @ bd_s
z_s = 0.25 * math.pi + b_s @ Q
rows = []
for t in (tstar + 0.2, tstar + 1.0, 3.0):
    tau = t - tstar
    b_cf = b_st + Bw @ (C0 * np.cos(Om * tau) + Cd0 / Om * np.sin(Om * tau))
    bd_cf = Bw @ (-C0 * Om * np.sin(Om * tau) + Cd0 * np.cos(Om * tau))
    Pi_t = A.Pi(t)
    v_cf = (Pi_t + 2 * math.pi / s.gamma * (e @ bd_cf)) / mt
    intPi = s.mu * (A.vc * tau + s.gh * (0.5 * (t - A.tc)**2 - 0.5 * (tstar - A.tc)**2))
    z_cf = z_s + (intPi + 2 * math.pi / s.gamma * (e @ (b_cf - b_s))) / mt
    y = A.pen_sol.sol(t)
    bd_num, v_num = A.velocities(1.0, y[N:2 * N], t)
    rows.append((f"{t:.4f}", f"{np.abs(b_cf - y[:N]).max() / np.abs(y[:N]).max():.1e}",
                 f"{v_cf:.10f}", f"{v_num:.10f}", f"{z_cf - y[2 * N]:.1e}"))
print("b(t) = b_st + B (C0 cos Om t + C0'/Om sin Om t), v = (Pi + (2pi/gamma) e.b')/(mu+m_a),")
print("z = z* + (int Pi dt + (2pi/gamma) e.(b - b*))/(mu + m_a):")
print(table(rows, ["t", "rel db", "v closed", "v integrated", "dz"]))
mu_c = linalg.eigh(s.K, M, eigvals_only=True)
print("lowest wet frequencies, clamped frame (M) vs free body (M_free), Omega = sqrt(mu/alpha):")
print("  frame held:", np.array2string(np.sqrt(mu_c[:4] / s.alpha), precision=5))
print("  free body :", np.array2string(Om[:4], precision=5))

# ------------------------------------------------------------------ 4. without P_e
print()
print("=" * 78)
print("4. the body equation without P_e (M V' = M g - F): what it changes (N = 12, form B)")
print("=" * 78)


class NoPe(FormB):
    """(M15) without d P_e/dt: the v-row of (M16) loses -(2 pi/gamma) P (not symmetric)."""

    def state_parts(self, t, y):
        s = self.s
        orig = s.bordered

        def bordered_noPe(a):
            Amat = orig(a)
            Amat[-1, :-1] += 2 * math.pi / s.gamma * s.P
            return Amat
        s.bordered = bordered_noPe
        try:
            return super().state_parts(t, y)
        finally:
            s.bordered = orig


sB = Setup(cone, 12, mass=Mb, g=9.81)
tt = np.array([0.5, 0.9, 1.5, 2.0, 3.0])
with_pe, _ = FormB(sB).run(3.0 + 1e-9, tt)
sB2 = Setup(cone, 12, mass=Mb, g=9.81)
without, _ = NoPe(sB2).run(3.0 + 1e-9, tt)
rows = []
Fmax = max(abs(o["F"]) for o in with_pe)
for o1, o2 in zip(with_pe, without, strict=True):
    rows.append((f"{o1['t']:.2f}", f"{o1['v']:.8f}", f"{o2['v']:.8f}",
                 f"{(o2['v'] - o1['v']) / o1['v']:.1e}", f"{o1['F']:.5f}", f"{o2['F']:.5f}",
                 f"{(o2['F'] - o1['F']) / Fmax:.1e}"))
print(table(rows, ["t", "v (with P_e)", "v (without)", "rel dv", "F (with)", "F (without)",
                   "dF/max|F|"]))
