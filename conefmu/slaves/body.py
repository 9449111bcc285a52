"""DropBody: the FMI 2.0 co-simulation slave of the body of a coupled drop test, a thin
adapter over `model.dynamics.body.RigidBody`.

No physics here: parameters become a RigidBody, `do_step(t, h)` advances it with the inputs
read at t (held over the step, or continued linearly with `extrapolate` = 1), outputs are
its V, z and acc. The cone (ConeFMU, motion = input) gives the force; the body gives the
speed back (docs/fmi.md, "The coupled drop"; examples/drop_test).

Which force the body integrates is chosen by the Boolean parameter `corrected`, not guessed
from the inputs' values: an input left unconnected keeps its start value, and a connected
one can be exactly 0 as well (before contact, F_rest and m_added ARE 0), so no value tells
"unconnected" from "connected and zero"; a parameter says what the system file meant.

* corrected = false (default, the plain explicit exchange): M V' = M g - (F + Pdot_e);
  m_added and F_rest are not read.
* corrected = true (the added-mass-corrected exchange): (M + m_added) V' = M g -
  (F_rest + Pdot_e), F_rest = F - m_added acc from the cone; F is not read. m_added is the
  cone's m_added (the water's added mass) with its F_rest, or its m_interface with
  F_rest_interface (docs/physics.md M41: the mass the body feels at an instant, negative
  in the paper's cases; M + m_added must stay positive).

Pdot_e [N] is the rate of change of the shell's elastic momentum (docs/physics.md (M14),
(M15): d/dt (M V + P_e) = M g - F), an input that is 0 unconnected: with the cone's output
of that name connected, the coupled body obeys the monolithic free drop's equation (M15),
whose shell is part of the body's mass M; without it the shell's elastic momentum is left
out (4e-4 of M V0 at mass ratio 100, 1.7e-2 at 5 kg for case 1). The slave adds it to the
force it passes to RigidBody: the force on the body is the cone's F plus that rate.
"""

from __future__ import annotations

import math

import numpy as np

from conefmu.fmi import DefaultExperiment, FmiSlave, SlaveError, StepDiscard

from model.core import statedata
from model.dynamics.body import RigidBody

__all__ = ["DropBody"]


class DropBody(FmiSlave):
    """A rigid body falling under gravity, pushed up by the cone's force: the body of a
    partitioned (co-simulated) drop test."""

    author = "conefmu"
    description = ("Rigid falling body of a coupled drop test: (M + m_added) V' = M g - F_rest "
                   "(corrected) or M V' = M g - F (plain), plus the shell's elastic momentum "
                   "rate Pdot_e")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.01, step_size=1e-5)
    discard_exceptions = (StepDiscard, ArithmeticError)
    check_finite_outputs = False          # _publish checks its three values
    # as ConeFMU: a bad parameter fails fmi2ExitInitializationMode, except in libcosim
    # (which would end the process), where every doStep discards naming it (docs/fmi.md)
    init_error_policy = "auto"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mass, self.g, self.V0, self.z0 = 5.0, 9.81, 8.28, 0.0
        self.extrapolate, self.corrected = 0, False
        self.F = self.m_added = self.F_rest = self.Pdot_e = 0.0
        par = self.parameter
        par("mass", unit="kg", min=1e-9, max=1e12,
            description="mass of the whole body, frame and shell [kg]")
        par("g", unit="m/s2", min=0.0, max=1e3, description="gravity on the body")
        par("V0", unit="m/s", min=-1e3, max=1e3,
            description="speed of the body at the start, downward positive")
        par("z0", unit="m", min=-1e3, max=1e3,
            description="depth of the cone's vertex below the undisturbed surface at the "
                        "start (negative above the water: the cone's z0 with the sign turned)")
        par("extrapolate", vtype=int, min=0, max=1,
            description="0: inputs held over a communication step; 1: continued linearly "
                        "with the slope of the last two steps' values")
        par("corrected", vtype=bool,
            description="false: plain exchange, M V' = M g - F - Pdot_e; true: added-mass "
                        "corrected, (M + m_added) V' = M g - F_rest - Pdot_e")
        inp = self.input
        inp("F", unit="N", min=-1e12, max=1e12,
            description="hydrodynamic force on the cone, upward positive (read if "
                        "corrected = false)")
        inp("m_added", unit="kg", min=-1e12, max=1e12,
            description="added mass the body feels (read if corrected = true): the cone's "
                        "m_added (the water's) or m_interface (M41, may be negative; "
                        "mass + m_added must stay > 0)")
        inp("F_rest", unit="N", min=-1e12, max=1e12,
            description="the force less its added-mass part, F - m_added acc (read if "
                        "corrected = true)")
        inp("Pdot_e", unit="N", min=-1e12, max=1e12,
            description="rate of change of the shell's elastic momentum, downward positive "
                        "(0 if unconnected)")
        out = self.output
        out("V", unit="m/s", description="speed of the body, downward positive", slot=0)
        out("z", unit="m", description="depth of the cone's vertex below the undisturbed "
                                       "surface (negative above it)", slot=1)
        out("acc", unit="m/s2", description="acceleration of the body dV/dt at the start of "
                                            "the next step, from the inputs last read",
            slot=2)
        self.output_values[:] = [self.V0, self.z0, self.g]
        self._body = None
        self._t_comm = 0.0

    # -------------------------------------------------------------- hooks
    def validate_parameters(self):
        super().validate_parameters()
        try:
            self._new_body = RigidBody(self.mass, g=self.g, V0=self.V0, z0=self.z0,
                                       extrapolate=int(self.extrapolate))
        except (ValueError, TypeError) as exc:
            raise SlaveError(f"invalid parameter: {exc}") from None

    def on_exit_initialization(self):
        self._body = self._new_body
        self._t_comm = self.experiment_start
        self._publish()

    def step(self, current_time, step_size):
        self.check_step(self._body is not None, current_time, step_size, self._t_comm)
        body = self._body
        saved = body.get_state()
        try:
            if self.corrected:
                Fr = self.F_rest + self.Pdot_e
                body.step(current_time - self.experiment_start, step_size, F=Fr,
                          m_added=self.m_added, F_rest=Fr)
            else:
                body.step(current_time - self.experiment_start, step_size,
                          F=self.F + self.Pdot_e)
            self._publish()
        except (ValueError, ArithmeticError) as exc:
            body.set_state(saved)            # a discarded step leaves the body as it was
            raise StepDiscard(f"at t = {current_time!r} s: {exc}") from None
        self._t_comm = current_time + step_size
        return True

    def _publish(self):
        b = self._body
        values = (b.V, b.z, b.acc)
        if not all(math.isfinite(v) for v in values):
            raise ArithmeticError(f"non-finite body state V, z, acc = {values}")
        self.publish(values)

    # --------------------------------------------------------------- state
    # Plain data only (conefmu/fmi/state.py): the body's get_state, the outputs, the last
    # communication point and the experiment's start time.
    _STATE_FIELDS = ("variables", "body", "values", "t_comm", "start_time")

    def get_full_state(self):
        state = super().get_full_state()
        state.update(body=None if self._body is None else self._body.get_state(),
                     values=np.array(self.output_values), t_comm=self._t_comm,
                     start_time=self.experiment_start)
        return state

    def set_full_state(self, state):
        """Restore a state of get_full_state, checked first; the body is built again from
        the state's parameters (as fmi2ExitInitializationMode would) and given its state."""
        if not isinstance(state, dict) or set(state) != set(self._STATE_FIELDS):
            raise SlaveError(f"FMU state: fields are not {', '.join(self._STATE_FIELDS)}")
        values = statedata.array("FMU state: values", state["values"],
                                 (len(self.output_values),))
        t_comm = statedata.real("FMU state: t_comm", state["t_comm"])
        start = statedata.real("FMU state: start_time", state["start_time"])
        body = state["body"]
        if body is not None and not isinstance(body, dict):
            raise SlaveError("FMU state: body is not a body state")
        super().set_full_state(state)                   # checked; sets the parameters
        if body is None:
            self._body = None
        else:
            self.validate_parameters()
            self._new_body.set_state(body)
            self._body = self._new_body
        self.experiment_start, self._t_comm = start, t_comm
        self.publish(values)
