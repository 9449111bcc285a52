"""Mutation testing of the physics (issue 15, item 3): break one term on purpose, in a copy of
the tree, and see (a) how much the outputs move and (b) which tests notice.

Each mutant is one edit: a text `old` replaced by `new` in one file, `old` asserted to occur
exactly once (a refactor that moves or rewrites the line makes this script fail loudly rather
than skip the mutant silently); a formula written twice in one file, in a step's stages and
at its end point, is changed in both (`also`: else the stepper crawls on a system at odds
with itself). For each mutant, in a fresh copy of the repository (without
.venv, .git, caches and compiled kernels) with its own CONEFMU_CACHE_DIR:

(a) the effect: `model.simulate` of the EFFECT_CASES in the mutated copy (a subprocess running
    this file with --_outputs), against the same in an unmutated copy: for each output (a, F,
    w_max, the strains at four gauges, V) the largest change over the run relative to the
    largest magnitude of the unmutated output, max_t |x' - x| / max_t |x|; a case that fails
    (WagnerBreakdown, SolverError, anything) counts as an infinite effect;
(b) the tests: pytest -q -p no:cacheprovider (no -x) on the mutant's test set in the copy, with
    a junit xml naming each failed test; a test that also fails on the unmutated copy (the
    baseline) does not count as a kill.

Where the C kernel and Python mirror each other. The compiled Radau kernel
(model/integrate/radau_kernel.c) evaluates the impact stage's right-hand side (3.19), (3.37),
(M9), (M13), (M19), (M21), (M22) and M = I + gamma S itself; the loads (3.35), (3.40), the
force, the penetration stage, the strains and everything after the step are Python only. So:
* a mutant of a Python line with a C mirror runs with CONEFMU_KERNEL=numpy (kernel "numpy" in
  the table: the numpy code then runs every step, the mutated formula is really used);
* the same formula is mutated in the C file as its own mutant ("... (C)"), run with the kernel
  (kernel "c"). The kernel's library file is named by the hash of its source
  (model/integrate/kernel.py), so a mutated C file is compiled afresh into the copy's private
  cache; the unmutated one is reused from the baseline's cache;
* every other mutant runs with the kernel.
A mutant of model/core/ starts from an empty table cache (the disk tables are keyed by their
parameters, not by the code, so a seeded cache would hide it); the others start from a copy
of the baseline's cache (tables and the unmutated kernel).

Which failing tests are independent. INDEPENDENT below lists the test functions that assert
against a reference made without the code under test: a paper figure, a closed form, a
second method (an integration written in the test, quadrature, finite elements, mpmath), a
conservation law, or a reference CSV of tests/reference/ (named by the issue as one). Every
other test (a comparison of the C kernel with its numpy mirror, of an integrator with another
on the code's own right-hand side, of two runs of the code, input checks) counts as "other".
The goal (issue 15): every mutant whose effect exceeds 0.1 % on any output is caught by at
least two tests, one of them independent.

Run:   python bench/mutants.py [--only NAME ...] [--jobs N] [--tests FILE ...] [--out FILE]
       python bench/mutants.py --out docs/validation.md --resume   (the mutants not run yet)
       python bench/mutants.py --out docs/validation.md --from-json docs/validation.json
                                                 (rewrite the table, run nothing)
       python bench/mutants.py --list
       python bench/mutants.py --quick          (one cheap mutant, a tiny test set: smoke test)
Each mutant runs its own test set (IMPACT, STRAIN, MOTION, ... below: the tests that can see
it, chosen for cost), --tests overrides it for all.
It prints one line per mutant and a final `SUMMARY {json}` line (mutants, killed, survivors,
goal_met, not_meeting_goal). With --out (docs/validation.md) it writes the table there and
the rows as JSON beside it (validation.json); with --only the rows of the mutants run replace
their rows in that JSON and the table is rewritten from all rows.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THRESHOLD = 1e-3                       # 0.1 %: a smaller effect needs no test (issue 15)
# A mutant can make the solver crawl (a sign change turning the shell unstable): its six
# effect runs (a few seconds unmutated) are stopped after OUTPUTS_TIMEOUT and count as failed,
# its test set after TESTS_TIMEOUT (counted as one failure, not as independent).
OUTPUTS_TIMEOUT, TESTS_TIMEOUT = 240, 900
OUTPUTS = ("a", "F", "w_max", "strain", "V")

# ------------------------------------------------------------------ test sets
# A mutant runs the tests that can see it, chosen for cost: the whole physics suite for each
# of 78 mutants would take hours on two shared cores (about 150 s of CPU a mutant).
def _ids(path, *names):
    return tuple(f"{path}::{n}" for n in names)


SOLVER_PHYSICS = _ids("tests/test_solver.py", "test_rigid_limit",
                      "test_case1_shell_deflects_less_than_half_the_plate",
                      "test_case2_deflection_grows_more_than_4x_from_6_to_12",
                      "test_penetration_stage_exact", "test_exact_force_formula",
                      "test_improved_pressure_integrates_to_series_force",
                      "test_rigid_pressure_integrates_to_rigid_force",
                      "test_pressure_zero_on_dry_part")
SOLVER_STRAIN = _ids("tests/test_solver.py", "test_strain_decomposition",
                     "test_bending_strains_are_derivatives_of_w",
                     "test_membrane_strains_from_quadrature", "test_clamped_edges",
                     "test_convergence_strains")
CLI_REFERENCE = ("tests/test_cli_simulate.py::test_simulate_reproduces_the_reference_csv",)
# tests/test_independent.py on three of its six cases (impulsive, dynamic, near breakdown):
# the other three cost 13 s of CPU more a mutant (a numpy-kernel mutant about three times it)
INDEPENDENT_3 = tuple(
    f"tests/test_independent.py::{f}[{c}]"
    for f in ("test_reference_keeps_wagner_condition", "test_trajectory_and_force_match_reference",
              "test_default_tolerance_meets_target", "test_bddot_against_finite_differences",
              "test_force_against_integrated_pressure", "test_improved_pressure_and_series_force",
              "test_impulse_equals_fluid_momentum")
    for c in ("case1", "case2_V12", "alu_4deg")) + \
    _ids("tests/test_independent.py", "test_momentum_derivation[case1]",
         "test_momentum_derivation[alu_4deg]")
IMPACT = INDEPENDENT_3 + ("tests/test_reference.py",) + SOLVER_PHYSICS + CLI_REFERENCE
PENETRATION = IMPACT + ("tests/test_robustness.py::"
                        "test_penetration_stage_to_1000_T_sc_is_bounded_and_keeps_its_energy"
                        "[case1]",)
STRAIN = ("tests/test_reference.py",) + SOLVER_STRAIN + CLI_REFERENCE
MODAL = IMPACT + _ids("tests/test_modal_core.py", "test_dry_frequencies_case2_vs_paper",
                      "test_dry_frequencies_case2_vs_abaqus", "test_mean_wet_dry_ratios_vs_paper",
                      "test_dry_frequencies_vs_finite_elements")
KERNEL_MIRROR = _ids("tests/test_kernel.py", "test_the_c_wagner_condition_mirrors_the_python_one",
                     "test_the_newton_iteration_matches_the_numpy_code_on_one_step",
                     "test_stage_tables_equal_the_hydrodynamic_tables",
                     "test_end_point_kinematics_slope_and_jacobian_equal_the_numpy_ones",
                     "test_compiled_and_numpy_runs_take_the_same_steps",
                     "test_output_states_in_c_equal_a_root_and_kinematics_in_numpy[constant]",
                     "test_output_states_in_c_equal_a_root_and_kinematics_in_numpy[free]",
                     "test_output_states_in_c_equal_a_root_and_kinematics_in_numpy[prescribed]")
MOTION = ("tests/test_motion.py",) + _ids("tests/test_cli_simulate.py",
                                          "test_free_drop_columns_obey_newton",
                                          "test_speed_csv_is_followed")
MOTION_KERNEL = MOTION + ("tests/test_kernel_motion.py",)
INTERFACE = ("tests/test_coupling.py::test_interface_mass_is_the_response_of_F_body_to_the_body_"
             "acceleration", "tests/test_coupling.py::test_elastic_exchange_of_F_body_"
             "extrapolated_and_the_interface_mass",
             "tests/test_fmu_motion.py::test_interface_outputs_equal_the_library_stepped_alike",
             "tests/test_drop_cosim.py::test_ratio_100_at_T_sc_over_100_within_1e_3_with_the_"
             "force_extrapolated")
ITERATED = ("tests/test_motion.py::test_momentum_of_water_and_shell_is_the_impulse_of_the_force",
            "tests/test_coupling.py::test_iterated_exchange_meets_1_percent_at_ratio_0_1_where_"
            "every_explicit_one_fails",
            "tests/test_coupling.py::test_iterated_exchange_error_falls_like_h_squared",
            "tests/test_coupling.py::test_iterated_exchange_balances_momentum_at_every_"
            "communication_point")
QUICK_TESTS = ("tests/test_reference.py::test_library_reproduces_the_reference[case1]",
               "tests/test_reference.py::test_library_reproduces_the_reference[case2_V6]")
QUICK_CASES = ("case1",)

# Independent references (module docstring): file -> None (every test of the file) or the set
# of test functions (parameters stripped) that are.
INDEPENDENT = {
    # an integration of (3.19)-(3.37) with solve_ivp written in the test, loads by quadrature,
    # impulse against the fluid's momentum (docs/validation_independent.md)
    "tests/test_independent.py": None,
    # the reference CSVs of tests/reference/
    "tests/test_reference.py": {"test_library_reproduces_the_reference"},
    "tests/test_cli_simulate.py": {"test_simulate_reproduces_the_reference_csv",
                                   "test_free_drop_columns_obey_newton"},
    "tests/test_fmu.py": {"test_fmu_reproduces_the_reference_csv"},
    "tests/test_solver.py": {
        "test_rigid_limit",                              # closed form (3.43)
        "test_case1_shell_deflects_less_than_half_the_plate",   # paper, §4
        "test_case2_deflection_grows_more_than_4x_from_6_to_12",  # paper, fig. 8
        "test_bending_strains_are_derivatives_of_w",     # finite differences of w
        "test_membrane_strains_from_quadrature",          # quadrature of (2.17)-(2.18)
        "test_clamped_edges",                             # boundary conditions
        "test_improved_pressure_integrates_to_series_force",   # quadrature of (3.41)
        "test_rigid_pressure_integrates_to_rigid_force",  # closed form (3.43)
        "test_pressure_zero_on_dry_part",                 # the boundary condition
    },
    "tests/test_motion.py": {
        "test_rigid_free_drop_is_momentum_conservation",            # conservation
        "test_peak_deceleration_where_the_added_mass_is_two_sevenths_of_the_mass",  # closed form
        "test_a_stiff_shell_falls_like_the_rigid_cone",             # closed form (M31)
        "test_impulse_balance_of_the_elastic_free_drop",            # conservation
        "test_prescribed_variable_speed_against_an_integration_in_time",  # second method
        "test_prescribed_samples_reach_the_surface_at_the_closed_form_time",
        "test_first_contact_from_a_height",                          # closed form
        "test_free_drop_penetration_keeps_its_energy",               # conservation
        "test_the_pressure_integrated_over_the_wetted_disc_is_the_force",  # quadrature
        # second methods: the paper's constant-speed formulation (b, q), checked on its own
        # by tests/test_independent.py, as the limit of the motion's (b, p, t); the elastic
        # shell's dynamic solution as the stiff limit of the quasi-static model
        "test_penetration_stage_against_an_integration_in_time",     # second method
        "test_the_quasi_static_shell_is_in_equilibrium_with_its_loads",  # closed form
        "test_limits_reproduce_the_constant_speed_entry",
        "test_a_stiff_shell_deflects_like_the_quasistatic_cone",
        "test_momentum_of_water_and_shell_is_the_impulse_of_the_force",  # quadrature of F
    },
    "tests/test_coupling.py": {
        # a finite difference of F_body (M40) through the force and the kinematics
        "test_interface_mass_is_the_response_of_F_body_to_the_body_acceleration",
        # the iterated exchange against the monolithic model.FreeDrop (its own integration of
        # the body and the water together, no coupling code); not its momentum balance, which
        # checks the scheme with its own P_fe
        "test_iterated_exchange_meets_1_percent_at_ratio_0_1_where_every_explicit_one_fails",
        "test_iterated_exchange_error_falls_like_h_squared"},
    "tests/test_drop_cosim.py": {
        # the monolithic model.FreeDrop against ConeFMU + DropBody in libcosim
        "test_ratio_100_at_T_sc_over_100_within_1e_3_with_the_force_extrapolated"},
    "tests/test_modal_core.py": None,    # paper figures, mpmath, finite elements, quadrature
    "tests/test_robustness.py": {
        "test_penetration_stage_to_1000_T_sc_is_bounded_and_keeps_its_energy"},  # conservation
}


def independent(test_id: str) -> bool:
    """Whether the test `file::function[params]` is an independent reference (INDEPENDENT)."""
    path, _, name = test_id.partition("::")
    funcs = INDEPENDENT.get(path, set())
    return funcs is None or name.split("[", 1)[0] in funcs


# ------------------------------------------------------------------ the mutants
@dataclass(frozen=True)
class Mutant:
    name: str
    file: str
    old: str
    new: str
    equation: str
    tests: tuple = IMPACT
    kernel: str = "c"            # "c": the compiled kernel runs; "numpy": CONEFMU_KERNEL=numpy
    # the same formula written again in the same file (a step's stages and its end point):
    # (old, new) pairs changed with it, else the stepper crawls on an inconsistent system
    also: tuple = ()

    @property
    def fresh_tables(self) -> bool:
        return self.file.startswith("model/core/")


W, IMP, LOADS, PEN = ("model/dynamics/wagner.py", "model/dynamics/impact.py",
                      "model/dynamics/loads.py", "model/dynamics/penetration.py")
C, SHELL, MOT = ("model/integrate/radau_kernel.c", "model/core/shell.py",
                 "model/dynamics/motion.py")
NUM_PY = "v - np.add.reduce(Q * bdot, axis=-1)"
DEN_PY = "0.25 * math.pi + np.add.reduce(dQ * b, axis=-1)"
RB_PY = "r_b = -k.K_alpha_b + (g * k.adot * k.num * (2.0 * a**2 / math.pi))[:, None] * Q"
BDOT_PY = "k.bdot = _matvec(Minv, k.q - g * f)"
SLOPE_PY = "np.concatenate([k.bdot, -_matvec(self.K_alpha, k.b)], axis=1)"
POINT_PY = "slope = np.concatenate([k.bdot[0], -(self.K_alpha @ k.b[0])]) / k.adot[0]"
BDOT_END_C = "bdot[r] = q[r] - gamma * f[r];"
K_END_C = ("slope[N + r] = -kb / adot;", "u[N + r] = -kb / (adot * adot);")
MASS_PY = "np.linalg.inv(self.eye + self.gamma * S)"
MASS_C = "Li[r * N + c] = gamma * Si[r * N + c] + (r == c ? 1.0 : 0.0);"
FORCE_PY = "F = 2.0 * math.pi * (a * B + np.add.reduce(bddot * f, axis=-1))"
B_PY = "return (2.0 / math.pi) * a * adot * num"
T_PY = "return 0.25 * math.pi * np.asarray(a) + np.add.reduce(b * Q, axis=-1)"
C0_PY = "self.C0 = self.B.T @ (self.M @ b_star)"
CD0_PY = "self.Cdot0 = self.B.T @ (self.M @ bdot_star)"
XXM, TTM = "xx_m = -k * self.du()", "tt_m = -k * (self.u() + self.psi) / x"
MEFF_PY = "k.m_eff = m.mu + loads.added_mass(k.a) - (2 * math.pi / g) * (k.e * k.u).sum(axis=1)"
E_PY = "k.e = self.P - g * k.f"
PI_PY = "Pi = m.mu * (m.v_contact + m.G * (t - m.t_contact))"
V_PY = "k.v = (Pi + (2 * math.pi / g) * (k.e * x1).sum(axis=1)) / k.m_eff"
VDOT_PY = "k.vdot = (m.mu * m.G - 2 * math.pi * a * B"
SLOPE_M_PY = "-_matvec(self.K_alpha, k.b) - self.motion.gs * self.P,"
QS_LOAD = "alpha * (vdot - gs) * P"
M_INT_PY = 'self.m_interface = (m_a - (2 * math.pi / gamma) * d["eu"]) * wet'
EU_C = "for (int r = 0; r < N; r++) eu += e[r] * u[r];"
# the output path in C (radau_kernel.c impact_states): (3.35), (3.40), (M16), (3.20)
RB_FORCING_C = "double c = gamma * adot * num * (2.0 * (a * a) / PI);"
RB_C = "r_b[r] = -acc + c * Q[r] - (mot ? mo.gP[r] : 0.0);"
B_C = "double B = (2.0 / PI) * a * adot * num;"
VDOT_C = "vdot = (mo.mu * mo.G - 2 * PI * a * B"
UV_C = "for (int r = 0; r < N; r++) bddot[r] += u[r] * vdot;"
T_C = ("t = 0.25 * PI * x + bq + t0;", "double z = 0.25 * PI * a + bq;")


def _m(name, file, old, new, equation, tests=IMPACT, kernel="c", also=()):
    return Mutant(name, file, old, new, equation, tuple(tests), kernel, tuple(also))


def _both(name, py_old, py_new, c_old, c_new, equation, file=W, tests=IMPACT, py_also=(),
          c_also=()):
    """The same change in the Python line (numpy kernel) and in its C mirror (the kernel)."""
    return [_m(name, file, py_old, py_new, equation, tests, "numpy", py_also),
            _m(name + " (C)", C, c_old, c_new, equation, tuple(tests) + KERNEL_MIRROR, "c",
               c_also)]


MUTANTS: list[Mutant] = [
    # --- the seven of issue 15's table
    *_both("(3.37) denominator: Q'.b x 1.05", DEN_PY,
           "0.25 * math.pi + 1.05 * np.add.reduce(dQ * b, axis=-1)",
           "de += dQ[r] * b[r];", "de += 1.05 * dQ[r] * b[r];", "(3.37)"),
    *_both("(3.37) numerator: Q.b' x 1.05", NUM_PY, "v - 1.05 * np.add.reduce(Q * bdot, axis=-1)",
           "nu -= Q[r] * bdot[r];", "nu -= 1.05 * Q[r] * bdot[r];", "(3.37)"),
    *_both("(3.37) denominator: pi/4 x 1.01", DEN_PY,
           "1.01 * 0.25 * math.pi + np.add.reduce(dQ * b, axis=-1)",
           "double nu = v, de = PI_4;", "double nu = v, de = 1.01 * PI_4;", "(3.37)"),
    _m("C'(t*) without M (erratum 2 reverted)", PEN, CD0_PY,
       "self.Cdot0 = self.B.T @ bdot_star", "(3.21), NOTES erratum 2", PENETRATION),
    *_both("(3.35) forcing term x 1.05", RB_PY,
           RB_PY.replace("(g * k.adot", "(1.05 * g * k.adot"), RB_FORCING_C,
           RB_FORCING_C.replace("gamma * adot", "1.05 * gamma * adot"), "(3.35)", IMP),
    _m("force x 1.01", LOADS, FORCE_PY, FORCE_PY.replace("F = 2.0", "F = 1.01 * 2.0"),
       "NOTES exact force"),
    _m("membrane stiffness delta T x 1.01", "model/core/tables.py",
       "np.diag(self.lam4) + delta * self.T", "np.diag(self.lam4) + 1.01 * delta * self.T",
       "(3.18), (3.19)", MODAL),
    # --- (3.19): M b' = q - gamma f, q' = -K b / alpha, M = I + gamma S
    *_both("(3.19) sign of gamma f", BDOT_PY, "k.bdot = _matvec(Minv, k.q + g * f)",
           "Fi[r] = Yi[N + r] - gamma * fi[r];", "Fi[r] = Yi[N + r] + gamma * fi[r];", "(3.19)",
           IMP,
           c_also=[(BDOT_END_C, BDOT_END_C.replace("- gamma", "+ gamma"))]),
    *_both("(3.19) gamma f x 1.05", BDOT_PY, "k.bdot = _matvec(Minv, k.q - 1.05 * g * f)",
           "Fi[r] = Yi[N + r] - gamma * fi[r];",
           "Fi[r] = Yi[N + r] - 1.05 * gamma * fi[r];", "(3.19)",
           IMP, c_also=[(BDOT_END_C, BDOT_END_C.replace("- gamma", "- 1.05 * gamma"))]),
    *_both("(3.19) stiffness K b / alpha x 1.05", SLOPE_PY,
           "np.concatenate([k.bdot, -1.05 * _matvec(self.K_alpha, k.b)], axis=1)",
           "Fi[N + r] = -Fi[N + r] * inv_adot;",
           "Fi[N + r] = -1.05 * Fi[N + r] * inv_adot;", "(3.19)",
           IMP, py_also=[(POINT_PY, POINT_PY.replace("-(self", "-1.05 * (self"))],
           c_also=[(a, a.replace("-kb", "-1.05 * kb")) for a in K_END_C]),
    *_both("(3.19) sign of K b / alpha", SLOPE_PY,
           "np.concatenate([k.bdot, _matvec(self.K_alpha, k.b)], axis=1)",
           "Fi[N + r] = -Fi[N + r] * inv_adot;", "Fi[N + r] = Fi[N + r] * inv_adot;", "(3.19)", IMP,
           py_also=[(POINT_PY, POINT_PY.replace("-(self", "(self"))],
           c_also=[(a, a.replace("-kb", "kb")) for a in K_END_C]),
    *_both("(3.19) added mass gamma S x 1.05", MASS_PY,
           "np.linalg.inv(self.eye + 1.05 * self.gamma * S)", MASS_C,
           MASS_C.replace("gamma * Si", "1.05 * gamma * Si"), "(3.19)", IMP),
    # --- (3.35): M b'' = -K b / alpha + gamma a' (2 a^2 / pi) Q (1 - Q.b')
    *_both("(3.35) stiffness K b / alpha x 1.05", RB_PY,
           RB_PY.replace("-k.K_alpha_b", "-1.05 * k.K_alpha_b"), RB_C,
           RB_C.replace("-acc", "-1.05 * acc"), "(3.35)", IMP),
    *_both("(3.35) sign of the forcing term", RB_PY,
           RB_PY.replace(" + (g * k.adot", " - (g * k.adot"), RB_C,
           RB_C.replace("+ c * Q[r]", "- c * Q[r]"), "(3.35)", IMP),
    *_both("(3.35) M^-1 dropped (b'' = r_b)", "k.bddot = _matvec(Minv, r_b)", "k.bddot = r_b",
           "chol_solve(N, L, bddot);", "", "(3.35)", IMP),
    # --- (3.37) signs
    *_both("(3.37) sign of Q.b'", NUM_PY, "v + np.add.reduce(Q * bdot, axis=-1)",
           "nu -= Q[r] * bdot[r];", "nu += Q[r] * bdot[r];", "(3.37)"),
    *_both("(3.37) sign of Q'.b", DEN_PY, "0.25 * math.pi - np.add.reduce(dQ * b, axis=-1)",
           "de += dQ[r] * b[r];", "de -= dQ[r] * b[r];", "(3.37)"),
    # --- (3.40) B = (2/pi) a a' (1 - Q.b')
    *_both("(3.40) B x 1.05", B_PY, "return 1.05 * (2.0 / math.pi) * a * adot * num", B_C,
           "double B = 1.05 * (2.0 / PI) * a * adot * num;", "(3.40)", LOADS),
    *_both("(3.40) sign of B", B_PY, "return -(2.0 / math.pi) * a * adot * num", B_C,
           "double B = -(2.0 / PI) * a * adot * num;", "(3.40)", LOADS),
    # --- (3.20) t = pi a / 4 + b.Q
    _m("(3.20) b.Q x 1.05", W, T_PY,
       "return 0.25 * math.pi * np.asarray(a) + 1.05 * np.add.reduce(b * Q, axis=-1)", "(3.20)"),
    _m("(3.19) gamma f x 1.05 in the C output", C, "bdot[r] = Y[N + r] - gamma * f[r];",
       "bdot[r] = Y[N + r] - 1.05 * gamma * f[r];", "(3.19)", tuple(IMPACT) + KERNEL_MIRROR),
    _m("(3.20) b.Q x 1.05 in the C output root", C, T_C[0], T_C[0].replace("+ bq", "+ 1.05 * bq"),
       "(3.20)", tuple(IMPACT) + KERNEL_MIRROR,
       also=[(T_C[1], T_C[1].replace("+ bq", "+ 1.05 * bq"))]),
    _m("(3.20) sign of b.Q", W, T_PY,
       "return 0.25 * math.pi * np.asarray(a) - np.add.reduce(b * Q, axis=-1)", "(3.20)"),
    # --- (3.21) the penetration stage's start
    _m("(3.21) C(t*) x 1.05", PEN, C0_PY, "self.C0 = 1.05 * self.B.T @ (self.M @ b_star)",
       "(3.21)", PENETRATION),
    _m("(3.21) C'(t*) x 1.05", PEN, CD0_PY, "self.Cdot0 = 1.05 * self.B.T @ (self.M @ bdot_star)",
       "(3.21)", PENETRATION),
    _m("(3.21) sign of C'(t*)", PEN, CD0_PY, "self.Cdot0 = -self.B.T @ (self.M @ bdot_star)",
       "(3.21)", PENETRATION),
    # --- strains (2.19)-(2.20), NOTES erratum 3
    _m("strain: membrane xx x 1.05", SHELL, XXM, "xx_m = -1.05 * k * self.du()", "(2.19)", STRAIN),
    _m("strain: sign of membrane xx", SHELL, XXM, "xx_m = k * self.du()", "(2.19), erratum 3",
       STRAIN),
    _m("strain: membrane tt x 1.05", SHELL, TTM, "tt_m = -1.05 * k * (self.u() + self.psi) / x",
       "(2.19)", STRAIN),
    _m("strain: sign of w in membrane tt", SHELL, TTM, "tt_m = -k * (self.u() - self.psi) / x",
       "(2.19)", STRAIN),
    _m("strain: bending xx x 1.05", SHELL, "xx_b = self.d2psi", "xx_b = 1.05 * self.d2psi",
       "(2.20)", STRAIN),
    _m("strain: bending tt x 1.05", SHELL, "tt_b = self.dpsi / x", "tt_b = 1.05 * self.dpsi / x",
       "(2.20)", STRAIN),
    _m("strain: inner = membrane + bending", SHELL, '"xx_inner": xx_m - xx_b',
       '"xx_inner": xx_m + xx_b', "(2.20)", STRAIN),
    _m("strain: k = sqrt(delta/3) x 1.05", SHELL, "k = np.sqrt(delta / 3.0)",
       "k = 1.05 * np.sqrt(delta / 3.0)", "(2.19)", STRAIN),
    # --- the 23 motion mutants of docs/physics.md M.16
    _m("added mass in m_eff x 1.05", IMP, MEFF_PY,
       MEFF_PY.replace("loads.added_mass(k.a)", "1.05 * loads.added_mass(k.a)"), "(M21)",
       MOTION, "numpy"),
    _m("shell inertia P in e x 1.05", IMP, E_PY, "k.e = 1.05 * self.P - g * k.f", "(M13)",
       MOTION, "numpy"),
    _m("sign of the water part of e", IMP, E_PY, "k.e = self.P + g * k.f", "(M13)", MOTION,
       "numpy"),
    _m("gravity impulse x 1.05", IMP, PI_PY, PI_PY.replace("m.G *", "1.05 * m.G *"), "(M19)",
       MOTION, "numpy"),
    _m("modal momentum in v x 1.05", IMP, V_PY, V_PY.replace("(Pi + (2", "(Pi + 1.05 * (2"),
       "(M21)", MOTION, "numpy"),
    *_both("free-drop v' force term x 1.05", VDOT_PY,
           "k.vdot = (m.mu * m.G - 1.05 * 2 * math.pi * a * B", VDOT_C,
           "vdot = (mo.mu * mo.G - 1.05 * 2 * PI * a * B", "(M16)", IMP, MOTION),
    *_both("u v' in b'' x 1.05", "k.bddot = k.bddot + k.u * k.vdot[:, None]",
           "k.bddot = k.bddot + 1.05 * k.u * k.vdot[:, None]", UV_C,
           UV_C.replace("+= u[r]", "+= 1.05 * u[r]"), "(M16)", IMP, MOTION),
    _m("slope of the time unknown x 1.05", IMP, "np.ones((len(k.a), 1))], axis=1)",
       "1.05 * np.ones((len(k.a), 1))], axis=1)", "(M22)", MOTION, "numpy"),
    _m("added-mass term of F x 1.05", LOADS, "F + (added_mass(a) if m_a is None else m_a) * vdot",
       "F + 1.05 * (added_mass(a) if m_a is None else m_a) * vdot", "(M12)", MOTION),
    _m("mu + m_a(1) of the penetration stage x 1.05", PEN,
       "self.mu_a = motion.mu + float(loads.added_mass(1.0))",
       "self.mu_a = motion.mu + 1.05 * float(loads.added_mass(1.0))", "(M27)", MOTION),
    _m("sign of the body-mode coupling after t*", PEN,
       "self.M = M1 - self.kappa * np.outer(self.e, self.e) / self.mu_a",
       "self.M = M1 + self.kappa * np.outer(self.e, self.e) / self.mu_a", "(M27)", MOTION),
    _m("rigid v with m_a x 1.05", "model/dynamics/rigid.py",
       "v = mu * (vc + G * T) / (mu + ma)", "v = mu * (vc + G * T) / (mu + 1.05 * ma)", "(M30)",
       MOTION),
    _m("quasi-static d'Alembert load x 1.05", LOADS, QS_LOAD, "1.05 * " + QS_LOAD, "(M.10), (M5)",
       MOTION),
    _m("depth integral of a speed piece (c1 term) x 1.05", MOT,
       "return c0 * h + c1 * h2 / 2 + c2 * (h2 * h) / 3",
       "return c0 * h + 1.05 * c1 * h2 / 2 + c2 * (h2 * h) / 3", "(M.9)", MOTION),
    _m("sign of the depth shift after t*", PEN, "self.z_star + (Z - self.Z_star)",
       "self.z_star - (Z - self.Z_star)", "(M.9)", MOTION),
    _m("gs P in the impact stage's dp/da x 1.05", IMP, SLOPE_M_PY,
       "-_matvec(self.K_alpha, k.b) - 1.05 * self.motion.gs * self.P,", "(M22)", MOTION,
       "numpy"),
    *_both("sign of gs P in r_b", "r_b = r_b - m.gs * self.P", "r_b = r_b + m.gs * self.P",
           RB_C, RB_C.replace("- (mot ?", "+ (mot ?"), "(M13)", IMP, MOTION),
    _m("sign of gs in the quasi-static load", LOADS, QS_LOAD, "alpha * (vdot + gs) * P",
       "(M.10), (M5)", MOTION),
    _m("gs P of the free-drop penetration x 1.05", PEN,
       "s = self.e * self.muG / self.mu_a - motion.gs * P",
       "s = self.e * self.muG / self.mu_a - 1.05 * motion.gs * P", "(M27)", MOTION),
    _m("gs P of the prescribed penetration x 1.05", PEN,
       "self.s_hat = -motion.gs * (self.B.T @ P)",
       "self.s_hat = -1.05 * motion.gs * (self.B.T @ P)", "(M.9)", MOTION),
    _m("gs = 0 at contact for a prescribed speed", MOT,
       "self.v_contact, self.gs = float(np.ravel(v)[0]), float(np.ravel(vdot)[0])",
       "self.v_contact, self.gs = float(np.ravel(v)[0]), 0.0", "(M5)", MOTION),
    _m("sign of gs in the pressure's frame load", "model/results.py",
       'frame = ((d["vdot"] - gs) * (d["stage"] > 0))',
       'frame = ((d["vdot"] + gs) * (d["stage"] > 0))', "(M7)", MOTION),
    # --- (M41) the interface mass, ConeFMU's m_interface
    _m("(M41) shell part of the interface mass x 1.05", "model/solver.py", M_INT_PY,
       M_INT_PY.replace("- (2 * math.pi", "- 1.05 * (2 * math.pi"), "(M41)", INTERFACE),
    _m("(M41) e.M^-1 e x 1.05 in the C output", C, EU_C, EU_C.replace("+= e[r]", "+= 1.05 * e[r]"),
       "(M41)", INTERFACE + KERNEL_MIRROR),
    # --- (M34), (M42): the momentum P_fe and the iterated exchange
    _m("(M34) water's momentum 2 pi f.b' x 1.05", "model/dynamics/loads.py",
       "2.0 * math.pi * np.add.reduce(f * bdot, axis=-1)",
       "2.1 * math.pi * np.add.reduce(f * bdot, axis=-1)",
       "(M34)", ITERATED),
    _m("(M34) shell's elastic momentum x 1.05", "model/dynamics/loads.py",
       "- (2.0 * math.pi / gamma) * (bdot @ P))", "- 1.05 * (2.0 * math.pi / gamma) * (bdot @ P))",
       "(M34)", ITERATED),
    _m("(M42) the body's impulse x 1.05", "model/analysis/coupling.py",
       'body.step(t0, h, F=(out["P_fe"] - P0) / h)',
       'body.step(t0, h, F=1.05 * (out["P_fe"] - P0) / h)', "(M42)", ITERATED),
    _m("(M42) the cone not driven to the trial speed", "model/analysis/coupling.py",
       "out = side.step(t0, t1, V0, V_end=W)", "out = side.step(t0, t1, V0, V_end=None)",
       "(M42)", ITERATED),
    _m("(M42) input slope to V_end x 1.05", MOT,
       "slope = (self._finite_input(V_end, t1) / V0 - v) / (b - a)",
       "slope = (self._finite_input(V_end, t1) / V0 - v) / (1.05 * (b - a))", "(M42)",
       ITERATED),
    _m("gs P x 1.05 in the C stage right-hand sides", C,
       "Fi[N + r] = -(Fi[N + r] + mo->gP[r]) * inv_adot;",
       "Fi[N + r] = -(Fi[N + r] + 1.05 * mo->gP[r]) * inv_adot;", "(M22)", MOTION_KERNEL,
       also=[(a, a.replace("mo.gP[r]", "1.05 * mo.gP[r]"))
             for a in ("slope[N + r] = -(kb + mo.gP[r]) / adot;",
                       "u[N + r] = -(kb + mo.gP[r]) / (adot * adot);")]),
]

QUICK = "force x 1.01"


# ------------------------------------------------------------------ outputs (in the copy)
def effect_cases():
    """The runs whose outputs measure a mutant's effect: the paper's cases 1 and 2 (constant
    speed), an elastic free drop, a braked prescribed speed (gs != 0) and the quasi-static
    and rigid free drops (their closed forms are mutated too)."""
    import numpy as np

    from model import Cone, FreeDrop, PrescribedSpeed

    case1, case2 = Cone.case1(), Cone.case2()

    def braking(cone, c):
        t = np.linspace(-0.5, 3.0, 36) * cone.T_sc
        return PrescribedSpeed(t, cone.V - c * t)

    return {
        "case1": (case1, 20, {}),
        "case2": (case2, 20, {}),
        "drop case1 5 kg": (case1, 12, {"motion": FreeDrop(5.0, g=9.81)}),
        "braked case1": (case1, 12, {"motion": braking(case1, 2000.0)}),
        "quasistatic drop": (case1, 12, {"motion": FreeDrop(5.0, g=9.81), "model": "quasistatic"}),
        "rigid drop": (case1, 12, {"motion": FreeDrop(5.0, g=9.81), "model": "rigid"}),
    }


def write_outputs(path: str, only=None) -> None:
    """Run the effect cases (those named in `only`, default all) with the `model` on sys.path
    and save their outputs (json)."""
    import warnings

    import numpy as np

    import model
    from model.integrate import kernel

    out = {"_kernel": kernel.origin(), "_model": model.__file__}
    for name, (cone, N, kw) in effect_cases().items():
        if only and name not in only:
            continue
        t = np.linspace(0.0, 3.0 * cone.T_sc, 241)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = model.simulate(cone, N, t_eval=t, **kw)
                gauges = np.array([0.25, 0.5, 0.75, 0.95]) * cone.R
                s = res.strains(gauges)
                strain = np.concatenate([s[k] for k in ("xx_inner", "xx_outer", "tt_inner",
                                                        "tt_outer")], axis=1)
                out[name] = {"a": res.a.tolist(), "F": res.F.tolist(),
                             "w_max": res.w_max().tolist(), "strain": strain.tolist(),
                             "V": res.V.tolist()}
        except Exception as exc:          # any failure is an effect
            out[name] = {"error": f"{type(exc).__name__}: {exc}"[:200]}
    Path(path).write_text(json.dumps(out))


def effects(base: dict, mut: dict) -> dict:
    """Per case and output, max |x' - x| / max |x| (inf for a failed case); 0/0 = 0."""
    import numpy as np

    res = {}
    for case, ref in base.items():
        if case.startswith("_"):
            continue
        got = mut.get(case, {"error": "missing"})
        if "error" in ref:
            raise RuntimeError(f"the unmutated copy fails case {case}: {ref['error']}")
        if "error" in got:
            res[case] = {"error": got["error"]}
            continue
        row = {}
        for k in OUTPUTS:
            x, y = np.asarray(ref[k], dtype=float), np.asarray(got[k], dtype=float)
            scale = np.abs(x).max()
            diff = np.abs(y - x).max() if x.shape == y.shape else math.inf
            if not np.isfinite(diff):
                diff = math.inf
            row[k] = 0.0 if diff == 0.0 else (diff / scale if scale > 0 else math.inf)
        res[case] = row
    return res


def largest(eff: dict) -> tuple[float, str]:
    """The largest relative effect and where (output, case)."""
    best, where = 0.0, "-"
    for case, row in eff.items():
        if "error" in row:
            return math.inf, f"{case} fails: {row['error'][:80]}"
        for k, v in row.items():
            if v > best:
                best, where = v, f"{k}, {case}"
    return best, where


# ------------------------------------------------------------------ copies and runs
def make_copy(dest: Path, source: Path = ROOT) -> Path:
    """The tree without its venv, git, caches, compiled kernels and the run's own files."""
    ignore = shutil.ignore_patterns(".venv", ".git", "__pycache__", ".pytest_cache",
                                    ".hypothesis", "*.egg-info", "radau_kernel-*", "*.fmu",
                                    "build", "dist", "outputs.json", "junit.xml")
    shutil.copytree(source, dest, ignore=ignore)
    return dest


def check_applies(m: Mutant, root: Path = ROOT) -> None:
    """Fail unless each `old` of the mutant occurs exactly once in its file."""
    text = (root / m.file).read_text()
    for old, _ in ((m.old, m.new),) + m.also:
        n = text.count(old)
        if n != 1:
            raise SystemExit(f"mutant {m.name!r}: {old!r} occurs {n} times in {m.file} "
                             "(expected once): update bench/mutants.py")


def apply(copy: Path, m: Mutant) -> int:
    """Apply the mutant's edits; return the line number of the first."""
    check_applies(m, copy)
    path = copy / m.file
    text = path.read_text()
    line = text[:text.index(m.old)].count("\n") + 1
    for old, new in ((m.old, m.new),) + m.also:
        text = text.replace(old, new)
    path.write_text(text)
    return line


def env_for(copy: Path, cache: Path, kernel: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(copy), CONEFMU_CACHE_DIR=str(cache), MPLBACKEND="Agg",
               PYTHONDONTWRITEBYTECODE="1")
    env.pop("CONEFMU_NO_DISK_CACHE", None)
    if kernel == "numpy":
        env["CONEFMU_KERNEL"] = "numpy"
    else:
        env.pop("CONEFMU_KERNEL", None)
    return env


def run_outputs(copy: Path, env: dict, cases=None) -> dict:
    out = copy / "outputs.json"
    cmd = [sys.executable, str(copy / "bench" / "mutants.py"), "--_outputs", str(out)]
    if cases:
        cmd += ["--_cases", *cases]
    try:
        proc = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True,
                              timeout=OUTPUTS_TIMEOUT)
    except subprocess.TimeoutExpired:
        return {"_error": f"the six runs took over {OUTPUTS_TIMEOUT} s (the unmutated copy: "
                          "a few seconds)"}
    if proc.returncode != 0 or not out.exists():
        return {"_error": proc.stderr[-500:]}
    return json.loads(out.read_text())


def run_tests(copy: Path, env: dict, tests) -> dict:
    """pytest on `tests` in the copy: the ids of failed tests (failures and errors), counts."""
    xml = copy / "junit.xml"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf",
           f"--junitxml={xml}", *tests]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True,
                              timeout=TESTS_TIMEOUT)
    except subprocess.TimeoutExpired:
        return {"failed": [f"(the test set did not finish in {TESTS_TIMEOUT} s)"], "total": 0,
                "seconds": TESTS_TIMEOUT, "returncode": None}
    wall = time.perf_counter() - t0
    failed, total = [], 0
    if xml.exists():
        for case in ET.parse(xml).getroot().iter("testcase"):
            total += 1
            if case.find("failure") is not None or case.find("error") is not None:
                mod = case.get("classname", "").replace(".", "/")
                failed.append(f"{mod}.py::{case.get('name')}")
    elif proc.returncode != 0:
        failed.append(f"pytest did not run: {proc.stdout[-300:]} {proc.stderr[-300:]}")
    return {"failed": sorted(failed), "total": total, "seconds": round(wall, 1),
            "returncode": proc.returncode}


@dataclass
class Baseline:
    copy: Path
    cache: Path
    outputs: dict = field(default_factory=dict)
    failing: set = field(default_factory=set)
    cases: tuple | None = None


def baseline(work: Path, test_sets, log, cases=None, run_tests_too=True) -> Baseline:
    """The unmutated copy: its outputs per kernel and the tests that fail on it already."""
    copy = make_copy(work / "baseline")
    cache = work / "baseline-cache"
    b = Baseline(copy, cache, cases=cases)
    for kernel in sorted(test_sets):
        outs = run_outputs(copy, env_for(copy, cache, kernel), cases)
        if "_error" in outs:
            raise SystemExit(f"the unmutated copy does not run ({kernel}): {outs['_error']}")
        b.outputs[kernel] = outs
        log(f"baseline outputs ({kernel} kernel: {outs['_kernel']}, model from "
            f"{outs['_model']})")
    for kernel, tests in test_sets.items() if run_tests_too else ():
        r = run_tests(copy, env_for(copy, cache, kernel), sorted(tests))
        b.failing |= set(r["failed"])
        log(f"baseline tests ({kernel}): {r['total']} run, {len(r['failed'])} failing "
            f"{r['failed']} in {r['seconds']} s")
    return b


def run_mutant(m: Mutant, base: Baseline, work: Path, tests=None) -> dict:
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="mut-", dir=work))
    try:
        copy = make_copy(tmp / "tree", base.copy)   # the tree as it was at the start
        line = apply(copy, m)
        cache = tmp / "cache"
        if m.fresh_tables:
            cache.mkdir()
        else:
            shutil.copytree(base.cache, cache)
        env = env_for(copy, cache, m.kernel)
        outs = run_outputs(copy, env, base.cases)
        if "_error" in outs:
            eff = {"all": {"error": "the effect run crashed: " + outs["_error"][-150:]}}
        else:
            eff = effects(base.outputs[m.kernel], outs)
        size, where = largest(eff)
        t = run_tests(copy, env, tests or m.tests)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    failed = [f for f in t["failed"] if f not in base.failing]
    indep = [f for f in failed if independent(f)]
    needs = size > THRESHOLD
    goal = (not needs) or (len(failed) >= 2 and len(indep) >= 1)
    return {"name": m.name, "file": m.file, "line": line, "equation": m.equation,
            "kernel": m.kernel, "effect": size if math.isfinite(size) else "inf",
            "effect_where": where, "effects": eff, "tests_run": t["total"],
            "test_files": list(tests or m.tests), "failed": failed, "independent": indep,
            "killed": bool(failed), "goal": goal, "seconds": round(time.perf_counter() - t0, 1),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


# ------------------------------------------------------------------ the table
def _pct(x) -> str:
    if x == "inf" or (isinstance(x, float) and not math.isfinite(x)):
        return "run fails"
    return f"{100 * x:.3g} %"


def _short(test_id: str) -> str:
    path, _, name = test_id.partition("::")
    return f"{Path(path).stem.removeprefix('test_')}::{name}"


def classify(row: dict) -> dict:
    """The row's independent tests and verdict from its failed tests and effect, with the
    current INDEPENDENT (so a table rewritten from saved rows uses the script's mapping)."""
    row = dict(row)
    row["independent"] = [f for f in row["failed"] if independent(f)]
    row["killed"] = bool(row["failed"])
    size = math.inf if row["effect"] == "inf" else row["effect"]
    row["goal"] = bool(size <= THRESHOLD) or (len(row["failed"]) >= 2
                                              and bool(row["independent"]))
    return row


def summary(rows) -> dict:
    return {"mutants": len(rows), "killed": sum(r["killed"] for r in rows),
            "survivors": [r["name"] for r in rows if not r["killed"]],
            "goal_met": all(r["goal"] for r in rows),
            "not_meeting_goal": [r["name"] for r in rows if not r["goal"]]}


def write_table(rows, path: Path, command: str, seconds: float | None, history=None) -> None:
    rows = [classify(r) for r in rows]
    s = summary(rows)
    if history is None and path.with_suffix(".json").exists():
        history = json.loads(path.with_suffix(".json").read_text()).get("history")
    lines = [
        "# Mutation testing of the physics",
        "",
        "Written by `bench/mutants.py` (its docstring says how a mutant is applied and run). "
        "Each row is one deliberate edit of the physics in a copy of the tree; *effect* is "
        "the largest change of an output (a, F, w_max, the gauge strains, V) over the runs "
        "of case 1, case 2, an elastic free drop, a braked prescribed speed and the "
        "quasi-static and rigid free drops, relative to that output's largest magnitude; "
        "*failed* counts the tests of the mutant's test set that fail (tests failing on the "
        "unmutated copy too are not counted), *indep.* those against an independent "
        "reference (paper figure, closed form, second method, conservation law, reference "
        "CSV; the list is `INDEPENDENT` in the script). Goal (issue 15): every mutant whose "
        "effect exceeds 0.1 % is caught by at least two tests, one of them independent.",
        "",
        f"Command: `{command}`" + (f" ({seconds / 60:.0f} min)" if seconds else "") + ".",
        "",
        f"**Totals: {s['mutants']} mutants, {s['killed']} killed, "
        f"{len(s['survivors'])} survivors; goal met by "
        f"{s['mutants'] - len(s['not_meeting_goal'])} of {s['mutants']}"
        + (f" (not: {', '.join(s['not_meeting_goal'])})" if s["not_meeting_goal"] else "")
        + ".**",
        "",
        *([f"History: {history}", ""] if history else []),
        "| mutation | where | equation | kernel | effect (largest: output, case) | failed | "
        "indep. | tests that failed (first 4) | goal |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        shown = [_short(f) + (" *" if f in r["independent"] else "") for f in r["failed"][:4]]
        more = f" +{len(r['failed']) - 4}" if len(r["failed"]) > 4 else ""
        goal = "yes" if r["goal"] else "**no**"
        if r["goal"] and not (r["effect"] == "inf" or r["effect"] > THRESHOLD):
            goal = "yes (< 0.1 %)"
        lines.append(f"| {r['name']} | `{r['file']}:{r['line']}` | {r['equation']} | "
                     f"{r['kernel']} | {_pct(r['effect'])} ({r['effect_where']}) | "
                     f"{len(r['failed'])} | {len(r['independent'])} | "
                     f"{', '.join(shown) + more or '**none**'} | {goal} |")
    lines += ["", "`*`: an independent test. Kernel `numpy`: run with CONEFMU_KERNEL=numpy, "
              "since the compiled kernel mirrors that Python line (its C twin is the mutant "
              "marked (C)). The per-case effects and the full lists of failed tests are in "
              f"`{path.with_suffix('.json').name}`.", ""]
    path.write_text("\n".join(lines))
    saved = {"command": command, "rows": rows}
    if history:
        saved["history"] = history
    path.with_suffix(".json").write_text(json.dumps(saved, indent=1) + "\n")


# ------------------------------------------------------------------ main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run these mutants only")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--jobs", type=int, default=1, help="mutants run at once (default 1)")
    ap.add_argument("--tests", nargs="+", metavar="FILE", help="test set for every mutant")
    ap.add_argument("--out", type=Path, help="write the table here (and its .json beside it)")
    ap.add_argument("--quick", action="store_true",
                    help=f"smoke test: the mutant {QUICK!r}, case 1 and two tests")
    ap.add_argument("--work", type=Path, help="folder for the copies (default: a temp dir)")
    ap.add_argument("--resume", action="store_true",
                    help="run only the mutants without a row in the --out .json yet, and "
                         "merge them in (a long run stopped midway)")
    ap.add_argument("--from-json", type=Path, metavar="FILE",
                    help="run nothing: rewrite --out from saved rows (a .json written by "
                         "--out, or its .partial.json), classified with the current lists")
    ap.add_argument("--_outputs", help=argparse.SUPPRESS)
    ap.add_argument("--_cases", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._outputs:
        write_outputs(args._outputs, args._cases)
        return 0
    names = [m.name for m in MUTANTS]
    if len(set(names)) != len(names):
        raise SystemExit("mutant names must be unique")
    if args.list:
        for m in MUTANTS:
            print(f"{m.name}\t{m.file}\t{m.equation}\t{m.kernel}")
        return 0
    if args.from_json:
        saved = json.loads(args.from_json.read_text())
        order = {n: i for i, n in enumerate(names)}
        rows = sorted((r for r in saved["rows"] if r["name"] in order),
                      key=lambda r: order[r["name"]])
        if args.out:
            write_table(rows, args.out, saved.get("command", "python bench/mutants.py"), None)
        print("SUMMARY " + json.dumps(summary([classify(r) for r in rows])))
        return 0
    if args.resume:
        if not (args.out and args.out.with_suffix(".json").exists()):
            raise SystemExit("--resume needs --out with its .json written")
        done = {r["name"] for r in json.loads(args.out.with_suffix(".json").read_text())["rows"]}
        args.only = [n for n in names if n not in done]
        if not args.only:
            print("nothing to resume")
            return 0
    chosen = MUTANTS
    tests = tuple(args.tests) if args.tests else None
    if args.quick:          # a Python-only mutant: the numpy kernel spares a compilation
        chosen = [dataclasses.replace(m, kernel="numpy") for m in MUTANTS if m.name == QUICK]
        tests = tests or QUICK_TESTS
    elif args.only:
        unknown = [n for n in args.only if n not in names]
        if unknown:
            raise SystemExit(f"unknown mutants {unknown}; see --list")
        chosen = [m for m in MUTANTS if m.name in args.only]
    for m in chosen:                                  # every edit applies, before any run
        check_applies(m)
    t0 = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="conefmu-mutants-", dir=args.work))

    def log(msg):
        print(msg, flush=True)

    try:
        sets: dict = {}
        for m in chosen:
            sets.setdefault(m.kernel, set()).update(tests or m.tests)
        # --quick: case 1 only, and no baseline test run (its two tests pass on main)
        base = baseline(work, sets, log, QUICK_CASES if args.quick else None,
                        run_tests_too=not args.quick)
        rows = []
        with concurrent.futures.ThreadPoolExecutor(max(1, args.jobs)) as pool:
            futures = {pool.submit(run_mutant, m, base, work, tests): m for m in chosen}
            for fut in concurrent.futures.as_completed(futures):
                r = fut.result()
                rows.append(r)
                if args.out:                     # so far: a long run killed midway keeps its rows
                    partial = Path(str(args.out) + ".partial.json")
                    partial.write_text(json.dumps({"command": "python bench/mutants.py " +
                                                   " ".join(sys.argv[1:]) + " (partial)",
                                                   "rows": rows}, indent=1) + "\n")
                log(f"MUTANT {r['name']!r}: effect {_pct(r['effect'])} ({r['effect_where']}), "
                    f"{len(r['failed'])} failed ({len(r['independent'])} independent) of "
                    f"{r['tests_run']}, goal {'met' if r['goal'] else 'NOT met'}, "
                    f"{r['seconds']} s: {[_short(f) for f in r['failed'][:6]]}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    order = {n: i for i, n in enumerate(names)}
    rows.sort(key=lambda r: order[r["name"]])
    seconds = time.perf_counter() - t0
    if args.out:
        command = "python bench/mutants.py " + " ".join(
            a for a in (argv if argv is not None else sys.argv[1:]) if a not in (args.only or ())
            or args.resume)
        json_path = args.out.with_suffix(".json")
        if args.only and json_path.exists():
            old = json.loads(json_path.read_text())
            ran = {r["name"] for r in rows}
            rows = sorted([r for r in old["rows"] if r["name"] not in ran and r["name"] in order]
                          + rows, key=lambda r: order[r["name"]])
            command = old["command"] + f"; then `{command}`"
        write_table(rows, args.out, command, None if args.only else seconds)
        Path(str(args.out) + ".partial.json").unlink(missing_ok=True)
    rows = [classify(r) for r in rows]
    print("SUMMARY " + json.dumps({**summary(rows), "seconds": round(seconds, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
