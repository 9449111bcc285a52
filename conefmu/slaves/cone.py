"""ConeFMU: the FMI 2.0 co-simulation slave, a thin adapter over `model.Solver`.

No physics here: parameters become a `model.Cone`, `do_step(t, h)` advances the solver to
t + h (time since the start of the experiment), outputs are read off its snapshot. The FMU
therefore gives exactly the library's numbers; the communication step never changes them.
`build_fmu.py` subclasses `ConeFMUBase` with the number of b[n] outputs fixed (`n_max`).

Motion (parameter `motion`): "constant" (the paper: speed V), "free_drop" (a body of `mass`
under gravity `g`, speed V at t = 0) or "input": the speed is the input V_in, read at the
start of each communication step and continued linearly over it with the slope of the last
two values read (held over the first step; with `start_at_V` the first step's speed is the
parameter V instead; with `input_end` it goes linearly to the input V_in_end at the step's
end, for a master that repeats steps from saved states, and the output P_fe gives the body
the step's impulse: docs/coupling.md §5); see model.dynamics.motion.InputSpeed.

For a coupled drop (issue 17, conefmu.cosim) it also gives F_rest = F - m_added acc (the
force less its added-mass part, acc the acceleration it was driven with) and Pdot_e, the
rate of change of the shell's elastic momentum (docs/physics.md (M14)), which a body FMU
needs to obey the monolithic drop's equation (M15).
At initialisation one log line beginning `kernel:` says which code runs radau13: the library
the FMU ships ("shipped"), one built on this host ("compiled") or its numpy code ("numpy").
"""

from __future__ import annotations

import math

import numpy as np
from pythonfmu.enums import Fmi2Causality

from conefmu.fmi import DefaultExperiment, FmiSlave, SlaveError, StepDiscard

import model
from model.analysis import fidelity
from model.core import statedata
from model.dynamics.motion import InputSpeed, MotionError
from model.integrate import DEFAULT_RTOL, kernel
from model.solver import W_MAX_POINTS

MOTIONS = ("constant", "input", "free_drop")

GAUGE_DEFAULTS = (0.25, 0.5, 0.75, 0.95)
STRAINS = ("xx_inner", "xx_outer", "tt_inner", "tt_outer")
_CONE = model.Cone()        # defaults: the paper's case 2 at V = 12 m/s
_B0 = 4                     # slot of b[1]: a, adot, F, w_max come first
_PER_GAUGE = 1 + len(STRAINS)


class ConeFMUBase(FmiSlave):
    """Elastic conical shell entering water (Wagner theory, normal modes): at constant speed,
    in a free drop or at the speed of an input."""

    n_max = 20
    author = "conefmu"
    description = ("Hydroelastic slamming of an elastic conical shell (Wagner theory, "
                   "normal-mode method): wetted radius, modal amplitudes, force, strains")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.04, step_size=1e-4)
    discard_exceptions = (StepDiscard, ArithmeticError, MotionError)
    # _publish checks its arrays at once; the generic check calls all 49 getters per step.
    check_finite_outputs = False
    # A bad parameter fails fmi2ExitInitializationMode (fmi2Fatal, the cause logged with
    # status error), except in libcosim, which would end the process (std::terminate): there
    # initialisation returns OK and doStep discards, the cause logged with status error both
    # times (README, "Errors").
    init_error_policy = "auto"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        c = _CONE
        self.h, self.beta, self.V, self.R = c.h, c.beta, c.V, c.R
        self.E, self.rho_s, self.nu, self.rho = c.E, c.rho_s, c.nu, c.rho
        self.N = min(20, self.n_max)
        self.rtol = DEFAULT_RTOL
        self.fidelity = "shell"
        self.tolerance = 0.05
        self._gauges = list(GAUGE_DEFAULTS)
        par = self.parameter
        par("h", unit="m", min=1e-6, max=1.0, description="shell thickness (h < R)")
        par("beta", unit="rad", display_unit="deg", min=1e-6, max=math.radians(30),
            description="deadrise angle of the cone, 0 < beta <= 30 deg")
        par("V", unit="m/s", min=1e-6, max=1e3, description="constant entry speed")
        par("N", vtype=int, min=1, max=self.n_max, description="number of plate modes")
        par("R", unit="m", min=1e-6, max=1e3, description="length of the cone generator")
        par("E", unit="Pa", min=1e3, max=1e15, description="Young's modulus of the shell")
        par("rho_s", unit="kg/m3", min=1.0, max=1e5, description="density of the shell")
        par("nu", unit="1", min=1e-6, max=0.499999, description="Poisson ratio, 0 < nu < 0.5")
        par("rho", unit="kg/m3", min=1.0, max=1e5, description="density of the liquid")
        par("rtol", unit="1", min=1e-12, max=1e-3,
            description="relative tolerance of the time integration (Radau IIA of order "
                        "13; an rtol above 1e-5 runs at 1e-5); with fidelity = auto the plan "
                        "sets it")
        par("fidelity", vtype=str,
            description="model: shell (the paper's cone), plate (Scolan, delta = 0), "
                        "quasistatic (rigid-cone load on the static shell), rigid (closed "
                        "form), or auto (the cheapest that meets 'tolerance', model.plan)")
        par("tolerance", unit="1", min=1e-6, max=0.999,
            description="relative error allowed on force, deflection and strain histories "
                        "when fidelity = auto")
        for k in range(4):
            par(f"gauge{k + 1}.x_rel", unit="1", min=1e-6, max=1.0,
                description=f"strain gauge {k + 1}: position along the generator, x/R in (0, 1]",
                getter=lambda k=k: self._gauges[k],
                setter=lambda v, k=k: self._gauges.__setitem__(k, float(v)))
        # The Real outputs are slots of one vector (FmiSlave.output_values), in this order:
        # a, adot, F, w_max, b[1..n_max], per gauge w and the four strains, then the body's
        # V_body, z, acc, m_added, then F_rest and Pdot_e; _publish computes it with two
        # matrix-vector products and sets it at once.
        self._stage = 1
        out = self.output
        out("a", unit="m", description="wetted radius of the cone (R once fully wetted)",
            slot=0)
        out("adot", unit="m/s", description="speed of the contact line", slot=1)
        out("stage", vtype=int, description="1: impact stage (a < R), 2: penetration stage",
            getter=lambda: self._stage)
        out("F", unit="N", description="hydrodynamic force on the cone (upward)", slot=2)
        out("w_max", unit="m", description="largest |normal deflection| over the shell now",
            slot=3)
        for n in range(self.n_max):
            out(f"b[{n + 1}]", unit="m",
                description=f"amplitude of plate mode {n + 1} (0 if {n + 1} > N)",
                slot=_B0 + n)
        g0 = _B0 + self.n_max
        for k in range(4):
            out(f"gauge{k + 1}.w", unit="m", description=f"normal deflection at gauge {k + 1}",
                slot=g0 + k * _PER_GAUGE)
            for j, name in enumerate(STRAINS):
                surface = "inner (dry, upper)" if "inner" in name else "outer (wetted)"
                direction = "along the generator" if name.startswith("xx") else "azimuthal"
                out(f"gauge{k + 1}.eps_{name}", unit="1",
                    description=f"strain {direction} on the {surface} surface at gauge "
                                f"{k + 1}, tension positive",
                    slot=g0 + k * _PER_GAUGE + 1 + j)
        self._body0 = g0 + 4 * _PER_GAUGE                       # slot of V_body
        # the motion (issue 13), declared last so that the variables above keep their
        # value references
        self.motion, self.mass, self.g, self.z0, self.V_in = "constant", 1000.0, 9.81, 0.0, c.V
        par("motion", vtype=str,
            description="motion of the cone: constant (speed V, the paper), free_drop (a body "
                        "of mass 'mass' under gravity 'g', speed V at t = 0) or input (the "
                        "speed is the input V_in; V only sets the scales)")
        par("mass", unit="kg", min=1e-6, max=1e12,
            description="mass of the whole body, frame and shell, for motion = free_drop "
                        "(more than the shell's own mass rho_s h pi R^2)")
        par("g", unit="m/s2", min=0.0, max=1e3,
            description="gravity on the body for motion = free_drop")
        par("z0", unit="m", min=0.0, max=1e3,
            description="initial height of the vertex above the water surface")
        self.input("V_in", unit="m/s", min=-1e3, max=1e3,
                   description="speed of the body, downward positive, for motion = input: read "
                               "at the start of each communication step and continued over "
                               "it linearly with the slope of the last two values read (held "
                               "over the first step)")
        self.start_at_V = 0
        par("start_at_V", vtype=int, min=0, max=1,
            description="motion = input, 1: over the first communication step the speed is the "
                        "parameter V, whatever V_in holds then (V_in is read from the second "
                        "step on); for masters that start every connection at 0 before any "
                        "output exists (FMPy's SSP loop), docs/fmi.md; 0: V_in throughout")
        b0 = self._body0
        out("V_body", unit="m/s", description="speed of the body, downward positive",
            slot=b0)
        out("z", unit="m", description="depth of the vertex below the undisturbed surface "
                                       "(negative before contact)", slot=b0 + 1)
        out("acc", unit="m/s2", description="acceleration of the body dV/dt (negative while "
                                            "the water decelerates it)", slot=b0 + 2)
        out("m_added", unit="kg", description="added mass of the wetted disc, 4 rho a^3 / 3",
            slot=b0 + 3)
        # the coupled drop (issue 17), declared last for the same reason
        out("F_rest", unit="N", description="the force less its added-mass part, F - m_added "
                                            "acc (acc the body acceleration the cone was "
                                            "driven with, the output acc)", slot=b0 + 4)
        out("Pdot_e", unit="N", description="rate of change of the shell's elastic momentum "
                                            "relative to the body, downward positive "
                                            "(docs/physics.md M14): the body's equation is "
                                            "M V' = M g - F - Pdot_e", slot=b0 + 5)
        # the interface mass (M41), declared last for the same reason
        out("m_interface", unit="kg",
            description="the mass the body feels at an instant, d(F + Pdot_e)/dV' at a fixed "
                        "state: m_added less what the shell's wet modes keep from "
                        "following the body (docs/physics.md M41); negative in the paper's "
                        "cases. For DropBody's corrected exchange in place of m_added",
            slot=b0 + 6)
        out("F_rest_interface", unit="N",
            description="F - m_interface acc: F_rest for the interface mass (connect with "
                        "m_interface and Pdot_e to DropBody's F_rest, m_added and Pdot_e)",
            slot=b0 + 7)
        # the iterated coupling (docs/coupling.md §5), declared last for the same reason
        out("P_fe", unit="N.s",
            description="momentum of the water and of the shell's elastic motion, downward "
                        "positive (docs/physics.md M34): M V_body + P_fe grows by M g t only; "
                        "an iterating master gives the body the mean force (P_fe(t1) - "
                        "P_fe(t0)) / h of each step", slot=b0 + 8)
        self.input_end, self.V_in_end = 0, c.V
        par("input_end", vtype=int, min=0, max=1,
            description="motion = input, 1: over each communication step the speed goes "
                        "linearly from V_in to the input V_in_end at the step's end (a master "
                        "that repeats steps from a saved state sets both, docs/coupling.md "
                        "§5); 0: V_in continued with the slope of the last two values")
        self.input("V_in_end", unit="m/s", min=-1e3, max=1e3,
                   description="speed of the body at the end of the communication step, for "
                               "motion = input with input_end = 1 (not read otherwise)")
        self.output_values[b0] = c.V
        self._values = np.array(self.output_values)               # what _publish fills
        self._solver = None
        self._t_comm = 0.0

    # -------------------------------------------------------------- hooks
    def validate_parameters(self):
        super().validate_parameters()
        try:
            cone = model.Cone(h=self.h, beta=self.beta, V=self.V, R=self.R, E=self.E,
                              rho_s=self.rho_s, nu=self.nu, rho=self.rho)
        except (ValueError, TypeError) as exc:
            raise SlaveError(f"invalid parameter: {exc}") from None
        if not 1 <= int(self.N) <= self.n_max:
            raise SlaveError(f"parameter N = {self.N} must be in 1..{self.n_max} (N_max of "
                             "this FMU; rebuild with build_fmu.py --n-max for more)")
        for k, x in enumerate(self._gauges):
            if not (math.isfinite(x) and 0.0 < x <= 1.0):
                raise SlaveError(f"parameter gauge{k + 1}.x_rel = {x} must be in (0, 1]")
        if self.fidelity not in fidelity.FIDELITIES:
            raise SlaveError(f"parameter fidelity = {self.fidelity!r} must be one of "
                             f"{', '.join(fidelity.FIDELITIES)}")
        if self.motion not in MOTIONS:
            raise SlaveError(f"parameter motion = {self.motion!r} must be one of "
                             f"{', '.join(MOTIONS)}")
        if self.motion == "input" and self.fidelity in ("rigid", "quasistatic"):
            raise SlaveError(f"parameter fidelity = {self.fidelity!r} needs the whole motion in "
                             "advance; with motion = input use shell, plate or auto")
        try:
            if self.motion == "free_drop":
                self._motion = model.FreeDrop(self.mass, g=self.g)
                self._motion.bind(cone, self.z0)          # checks mass against the shell
            elif self.motion == "input":
                self._motion = InputSpeed()
            else:
                self._motion = model.ConstantSpeed()
        except (ValueError, TypeError) as exc:
            raise SlaveError(f"invalid parameter: {exc}") from None
        self._cone = cone

    def on_exit_initialization(self):
        # The same choice as simulate(..., fidelity=...): one code path for FMU and library.
        options = {} if self.fidelity == "auto" else {"rtol": self.rtol}
        models = ("plate", "shell") if self.motion == "input" else fidelity.MODEL_ORDER
        kind, n_modes, options, plan = fidelity.resolve(
            self._cone, self.fidelity, self.tolerance, "shell", int(self.N), options,
            models=models)
        if plan is not None:
            self.log(f"fidelity auto: {plan.reason}")
        self._solver = model.Solver(self._cone, n_modes=n_modes, model=kind, motion=self._motion,
                                    z0=self.z0, **options)
        if self._solver.stepper is None:
            self.log(f"kernel: not used ({kind} is a closed form)")
        else:
            self.log(f"kernel: {kernel.describe()}")
        gauges = np.array(self._gauges)
        self._w_op = self._solver.deflection_operator(np.linspace(0.0, 1.0, W_MAX_POINTS))
        ops = self._solver.strain_operators(gauges)
        # b -> (w, 4 strains) at each gauge in the slot order: one (N, 4 x 5) operator
        per_gauge = [self._solver.deflection_operator(gauges)] + [ops[name] for name in STRAINS]
        self._gauge_op = np.ascontiguousarray(
            np.stack(per_gauge, axis=-1).reshape(n_modes, 4 * _PER_GAUGE))
        self._momentum_op = self._solver.elastic_momentum_operator()
        self._values = np.zeros(len(self.output_values))
        self._t_comm = self.experiment_start
        if self.motion == "input":
            self._publish_body_only(self.V if self.start_at_V else self.V_in)
        else:
            self._publish(self._solver.advance_to(0.0))

    def step(self, current_time, step_size):
        self.check_step(self._solver is not None, current_time, step_size, self._t_comm)
        t_new = current_time + step_size
        t0 = self.experiment_start
        if self.motion == "input":
            motion = self._solver.motion
            first = motion.last_input is None
            motion.extend(current_time - t0, t_new - t0,
                          self.V if first and self.start_at_V else self.V_in,
                          self.V_in_end if self.input_end else None)
        self._publish(self._solver.advance_to(t_new - t0))
        self._t_comm = t_new
        return True

    def _publish_body_only(self, V):
        """Outputs before the first step of an input-driven motion: nothing has moved yet."""
        v = self._values
        v[:] = 0.0
        v[self._body0:self._body0 + 9] = float(V), -float(self.z0), 0, 0, 0, 0, 0, 0, 0
        self.publish(v)

    def _publish(self, snap):
        """All Real outputs from the snapshot, into their slots at once (b[N+1..] stay 0)."""
        b, v, b0 = snap.b, self._values, self._body0
        v[0], v[1], v[2] = snap.a, snap.adot, snap.F
        v[3] = np.abs(b @ self._w_op).max()
        v[_B0:_B0 + len(b)] = b
        v[_B0 + self.n_max:b0] = b @ self._gauge_op
        v[b0], v[b0 + 1], v[b0 + 2], v[b0 + 3] = snap.V, snap.z, snap.acc, snap.m_added
        # F_rest: the acc the force was computed with is the snapshot's (for an input, the
        # slope of its continuation over the step just made, the output acc)
        v[b0 + 4] = snap.F - snap.m_added * snap.acc
        v[b0 + 5] = snap.bddot @ self._momentum_op
        v[b0 + 6], v[b0 + 7] = snap.m_interface, snap.F - snap.m_interface * snap.acc
        v[b0 + 8] = snap.P_fe
        if not np.isfinite(v).all():
            raise model.SolverError(f"non-finite outputs at t = {snap.t:.6g} s")
        self.publish(v)
        self._stage = int(snap.stage)

    # --------------------------------------------------------------- state
    # Plain data only (conefmu/fmi/state.py): the solver's get_state_data, the output vector
    # (the body's outputs included), stage, the last communication point and the
    # experiment's start time.
    _STATE_FIELDS = ("variables", "solver", "values", "stage", "t_comm", "start_time")

    def get_full_state(self):
        state = super().get_full_state()
        state.update(solver=None if self._solver is None else self._solver.get_state_data(),
                     values=np.array(self.output_values), stage=self._stage,
                     t_comm=self._t_comm, start_time=self.experiment_start)
        return state

    def set_full_state(self, state):
        """Restore a state of get_full_state, checked first. If the state's parameters are
        not those the solver was built with (or there is no solver yet: a fresh instance),
        the solver is built again from them, as fmi2ExitInitializationMode would."""
        if not isinstance(state, dict) or set(state) != set(self._STATE_FIELDS):
            raise SlaveError(f"FMU state: fields are not {', '.join(self._STATE_FIELDS)}")
        values = statedata.array("FMU state: values", state["values"],
                                 (len(self.output_values),))
        if state["stage"] not in (0, 1, 2) or type(state["stage"]) is not int:
            raise SlaveError(f"FMU state: stage {state['stage']!r} is not 0, 1 or 2")
        t_comm = statedata.real("FMU state: t_comm", state["t_comm"])
        start = statedata.real("FMU state: start_time", state["start_time"])
        solver = state["solver"]
        if solver is not None and not isinstance(solver, dict):
            raise SlaveError("FMU state: solver is not a solver state")
        params = [v for v in self.vars.values() if v.causality is Fmi2Causality.parameter]
        before = [v.getter() for v in params]
        super().set_full_state(state)                   # checked; sets the parameters
        self.experiment_start = start
        if solver is None:
            self._solver = None
        else:
            if self._solver is None or before != [v.getter() for v in params]:
                self.validate_parameters()
                self.on_exit_initialization()
            self._solver.set_state_data(solver)
        self.publish(values)
        self._values[:] = values
        self._stage, self._t_comm = state["stage"], t_comm


class ConeFMU(ConeFMUBase):
    """The default build: N_max = 20."""
    n_max = 20
