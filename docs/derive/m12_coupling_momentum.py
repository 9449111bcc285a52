"""Issue 17, the elastic cone: an impulse exchange with the instantaneous mass (tried, not
kept; docs/coupling.md, "The elastic cone").

The cone gives the body the momentum it took over its step, F_rest = [dP - m_i dV_c] / h
with P = P_f + P_e (fluid and elastic momentum, M.11.2, M18), dV_c its input's change, and
m_added = m_i, the instantaneous response of P to the frame's speed at fixed state (M41):
    m_i = rho R^3 [4 a^3 / 3 + 2 pi f.u - (2 pi / gamma) P.u],  u = M^-1 (P - gamma f),
about -0.96 M_s (the shell's mass less its clamped-mode residue). The body is RigidBody,
(M + m_i) V' = M g - F_rest (its check m_added >= 0 and its floor lifted here).
With m_i scaled by `scale` (argv[3]; 0: no correction). Jacobi, z0 = 2 mm, 0 < t <= 3 T_sc.
argv[4] = "force": the same correction in force form, F_rest = F_body - m_i acc with the
step-end F_body = F + dP_e/dt (M40), as the toy docs/derive/m08 did ("corrected, m = (M41)");
"jacobian": force form with m = h dF_body(t1)/dV_in, the cone's measured one-step response
to its input (one more step from a saved state per step: an interface Jacobian).

    python m12_coupling_momentum.py 0.1,100 100,30 1.0 [impulse|force|jacobian]
"""

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import model                                                # noqa: E402
from model.analysis import coupling as C                    # noqa: E402
from model.dynamics import body as B                        # noqa: E402
from model.dynamics.body import RigidBody                   # noqa: E402

# a negative m_added: lift RigidBody's input check and its floor (M + m_i > 0 for M > M_s)
B.RigidBody._inputs = lambda self, F, m, Fr: (F if Fr is None else float(Fr), float(m))
B.RigidBody.m_added_floor = -math.inf
cone = model.Cone.case1()
T, Z0 = cone.T_sc, 2e-3
RR3 = cone.rho * cone.R**3
SCALE = float(sys.argv[3]) if len(sys.argv) > 3 else 1.0
FORM = sys.argv[4] if len(sys.argv) > 4 else "impulse"


class ImpulseCone(C.ElasticCone):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.prev = None
        P = self.solver.system.P
        self.m0 = -2 * math.pi / cone.gamma * float(P @ P) * RR3      # a = 0: M^-1 = I

    def step(self, t0, t1, V_in):
        s = self.solver
        if FORM == "jacobian":
            return self.jacobian_step(t0, t1, V_in)
        s.motion.extend(t0, t1, V_in)
        st = s.states(np.array([t1]))                 # advance_to(t1) is st[0]
        sn, d = st[0], st.dimless
        a, f = min(float(d["a"][0]), 1.0), d["f"][0]
        P_tot = sn.m_added * sn.V + 2 * math.pi * RR3 * float(f @ sn.bdot) \
            + self._c_pe * float(s.system.P @ sn.bdot)
        m_i = self.m0
        if sn.stage > 0:
            _, _, _, ff, Minv = s.system.tables_at(np.array([a]))
            u = Minv[0] @ (s.system.P - cone.gamma * ff[0])
            m_i = RR3 * (4 / 3 * a**3 + 2 * math.pi * float(ff[0] @ u)
                         - 2 * math.pi / cone.gamma * float(s.system.P @ u))
        m_i *= SCALE
        P0, V0c = self.prev if self.prev is not None else (0.0, V_in)
        F_rest = (P_tot - P0 - m_i * (sn.V - V0c)) / (t1 - t0)
        if FORM == "force":
            F_rest = sn.F + self._c_pe * float(s.system.P @ sn.bddot) - m_i * sn.acc
        self.prev = (P_tot, sn.V)
        self.out = {"F": sn.F, "m_added": m_i, "acc": sn.acc, "F_rest": F_rest}
        return self.out


    def jacobian_step(self, t0, t1, V_in):
        s, m = self.solver, 0.0
        if s.motion.t_contact is not None:
            saved, dV = s.get_state(), 1e-6 * cone.V
            s.motion.extend(t0, t1, V_in + dV)
            sp = s.advance_to(t1)
            F_up = sp.F + self._c_pe * float(s.system.P @ sp.bddot)
            s.set_state(saved)
            out = C.ElasticCone.step(self, t0, t1, V_in)
            m = SCALE * (F_up - out["F_body"]) / dV * (t1 - t0)
        else:
            out = C.ElasticCone.step(self, t0, t1, V_in)
        self.out = dict(out, m_added=m, F_rest=out["F_body"] - m * out["acc"])
        return self.out


def run(ratio, div, extrapolate, t_end=3.0):
    M = C.mass_for_ratio(cone, ratio)
    h, n = T / div, int(round(t_end * div))
    side = ImpulseCone(cone, 20, Z0)
    body = RigidBody(M, 9.81, cone.V, -Z0, extrapolate=extrapolate)
    t = np.arange(n + 1) * h
    V, F = [cone.V], [0.0]
    bound = 1.05 * math.sqrt(M / (M - cone.rho_s * cone.h * math.pi * cone.R**2))
    try:
        for k in range(n):
            out, V_in = side.out, body.V
            side.step(t[k], t[k + 1], V_in)
            body.step(t[k], h, F=out["F"], m_added=out["m_added"], F_rest=out["F_rest"])
            V.append(body.V)
            F.append(side.out["F"])
            if abs(body.V) > bound * (cone.V + 9.81 * t[k + 1]):
                return None, "energy bound", M
    except ArithmeticError as exc:
        return None, f"{type(exc).__name__} at t = {t[k + 1]:.4g} s", M
    return C.Coupled(t, np.array(V), np.zeros(n + 1), np.array(F)), "", M


for ratio in [float(x) for x in sys.argv[1].split(",")]:
    for div in [int(x) for x in sys.argv[2].split(",")]:
        for ex in (0, 1):
            r, why, M = run(ratio, div, ex)
            if r is None:
                print(f"M/m_a(R) = {ratio:g} T_sc/{div} extrapolate={ex}: diverged ({why})")
                continue
            e = C.compare(r, C.reference_drop(cone, M, r.t, z0=Z0))
            print(f"M/m_a(R) = {ratio:g} T_sc/{div} extrapolate={ex}: e_V {e['e_V']:.2e}  "
                  f"e_F {e['e_F']:.2e}")
