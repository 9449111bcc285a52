"""Issue 17, the elastic cone: how much of the water's added mass does the force show within
one communication step? (docs/coupling.md, "The elastic cone")

The cone (model.Solver, N = 20, case 1, motion = input as ConeFMU drives it) is driven at
the constant speed V0 up to a wetted radius a, then over one step h its input's slope is
raised by dacc. The step-end change of F and of F_body = F + dP_e/dt (M40), divided by dacc,
is the mass the exchange sees in one step (for the rigid cone it is m_a = 4 rho a^3 / 3,
the whole added mass, at every h). Run from docs/derive with the project's venv.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import model                                                # noqa: E402
from model.dynamics.motion import InputSpeed                # noqa: E402

cone = model.Cone.case1()
T = cone.T_sc
c_pe = -cone.rho_s * cone.h * 2 * np.pi * cone.R**2          # P_e = c_pe P.b'  (M18)
M_s = cone.rho_s * cone.h * np.pi * cone.R**2
D_SLOPE = 1e-3                                               # in V0 / T_sc


def step_end(t_a, div, slope):
    h = T / div
    s = model.Solver(cone, 20, motion=InputSpeed())
    n = int(round(t_a / h))
    for k in range(n):
        s.motion.extend(k * h, (k + 1) * h, cone.V)
    s.advance_to(n * h)
    s.motion.extend(n * h, (n + 1) * h, cone.V)
    s.motion.pieces.coef[-1][1] += slope                    # the last step's slope only
    s.motion.pieces.version += 1
    snap = s.advance_to((n + 1) * h)
    return snap.F, snap.F + c_pe * float(s.system.P @ snap.bddot), snap.m_added, snap.a


print(f"M_s = {M_s:.4f} kg; masses in kg")
print(f"{'a/R':>6} {'h':>8} {'dF/dacc':>9} {'dF_body/dacc':>13} {'m_added':>8}")
dacc = D_SLOPE * cone.V / T
for t_a in (0.3 * T, 0.6 * T):
    for div in (1000, 300, 100, 30, 10):
        F0, Fb0, m_a, a = step_end(t_a, div, 0.0)
        F1, Fb1, _, _ = step_end(t_a, div, D_SLOPE)
        print(f"{a / cone.R:6.3f} {'T/' + str(div):>8} {(F1 - F0) / dacc:9.4f} "
              f"{(Fb1 - Fb0) / dacc:13.4f} {m_a:8.4f}")
