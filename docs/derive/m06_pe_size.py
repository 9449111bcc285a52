"""Size of the shell's elastic momentum P_e (M14) and of the shell-weight term g_s (M5).

P_e = -rho_s h int w_t dS = -2 pi rho_s h R^2 sum_n b'_n P_n (flat disc, cos(beta) -> 1;
the exact vertical component carries cos^2(beta)), with b'_n in m/s (res.bdot) and
P_n = int_0^1 psi_n r dr.

1. From the production code at constant speed (model.simulate, N = 20): max |P_e| against
   M V0 for case 1 (M = 5 kg) and case 2 (V = 12 and 6 m/s; M = 500, 1333 (= m_a(R)), 3000 kg).
2. Case 2, V0 = 12 m/s, free drop M = 1333 kg and 3000 kg (draft equations, N = 12): max |P_e|
   and the change of V when P_e is dropped is estimated by the size of P_e/(M V).
3. The shell's own weight (g_s in (M5)): free drop of case 1 with g_s = g against g_s = 0, and
   the static sag under the shell's weight for constant speed, against the largest deflection.
"""

import math

import numpy as np

from common import Cone, FormA, Setup, table
from model import simulate
from model.dynamics.loads import psi_moments as _psi_moments
from model import get_tables

rows = []
for name, cone, masses in (("case 1", Cone.case1(), (5.0,)),
                           ("case 2 V=12", Cone.case2(V=12.0), (500.0, 1333.3, 3000.0)),
                           ("case 2 V=6", Cone.case2(V=6.0), (500.0, 1333.3, 3000.0))):
    t = np.linspace(0, 3 * cone.T_sc, 3001)
    res = simulate(cone, n_modes=20, t_eval=t, rtol=1e-10)
    P = _psi_moments(get_tables(20, cone.nu).modes, np.array([1.0]))[0]
    Pe = -2 * math.pi * cone.rho_s * cone.h * cone.R**2 * (res.bdot @ P)
    Ms = cone.rho_s * cone.h * math.pi * cone.R**2
    i = int(np.argmax(np.abs(Pe)))
    for M in masses:
        rows.append((name, f"{M:g}", f"{Ms:.4g}", f"{np.abs(Pe).max():.4g}",
                     f"{t[i] / cone.T_sc:.3f}", f"{np.abs(Pe).max() / (M * cone.V):.2e}",
                     f"{np.abs(Pe).max() / (Ms * cone.V):.3f}"))
print("1. P_e at constant speed (production code, N = 20), over 0 <= t <= 3 T_sc:")
print(table(rows, ["case", "M [kg]", "M_s [kg]", "max|P_e| [kg m/s]", "at t/T_sc",
                   "max|P_e|/(M V0)", "max|P_e|/(M_s V0)"]))

print("\n2. case 2, V0 = 12 m/s, free drop (draft equations, N = 12):")
rows = []
cone = Cone.case2(V=12.0)
for M in (1333.3, 3000.0):
    s = Setup(cone, 12, mass=M, g=9.81)
    A = FormA(s)
    out, tstar = A.run(np.array([0.5]))
    out, tstar = A.run(np.linspace(0.02, 0.999, 120),
                       t_pen=np.linspace(tstar + 1e-3, tstar + 2.0, 300))
    Pe = np.array([o["Pe"] for o in out]) * cone.rho * cone.R**3 * cone.V
    V = np.array([o["v"] for o in out]) * cone.V
    rows.append((f"{M:g}", f"{tstar:.4f}", f"{V[-1]:.4f}", f"{np.abs(Pe).max():.4g}",
                 f"{np.abs(Pe / (M * V)).max():.2e}"))
print(table(rows, ["M [kg]", "t*/T_sc", "V(t*+2) [m/s]", "max|P_e| [kg m/s]",
                   "max|P_e|/(M V)"]))

print("\n3. the shell's own weight, case 1, M = 5 kg, g = 9.81, N = 12:")
cone = Cone.case1()
res = {}
for gs in (9.81, 0.0):
    s = Setup(cone, 12, mass=5.0, g=9.81, g_shell=gs)
    A = FormA(s)
    out, tstar = A.run(np.array([0.5, 0.9]), t_pen=np.array([1.5, 2.5]))
    res[gs] = out
rows = []
for o1, o0 in zip(res[9.81], res[0.0], strict=True):
    rows.append((f"{o1['t']:.4f}", f"{o1['v']:.9f}", f"{(o0['v'] - o1['v']) / o1['v']:.1e}",
                 f"{(o0['F'] - o1['F']) / abs(o1['F']):.1e}",
                 f"{np.abs(o0['bdot'] - o1['bdot']).max() / np.abs(o1['bdot']).max():.1e}"))
print(table(rows, ["t", "v (g_s = g)", "rel dv (g_s=0)", "rel dF", "rel db'"]))
s = Setup(cone, 20)
gh = 9.81 * cone.T_sc / cone.V
b_sag = -s.alpha * gh * np.linalg.solve(s.K, s.P)
x = np.linspace(0, 1, 401)
psi = s.tables.modes.psi(x)
w_sag = np.abs(b_sag @ psi).max() * cone.w_scale
r = simulate(cone, n_modes=20, t_eval=np.linspace(0, 3 * cone.T_sc, 601))
print(f"static sag under the shell's weight (constant speed, g_s = g): max |w| = {w_sag:.3e} m;"
      f" largest dynamic |w| of the run {r.w_max().max():.3e} m "
      f"(ratio {w_sag / r.w_max().max():.1e})")
