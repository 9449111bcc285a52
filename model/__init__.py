"""conefmu's physics: water entry of an elastic conical shell (Wagner theory, normal modes).

Layers, each importing only from those before it (tests/test_architecture.py checks it):
core (inputs, tables) -> dynamics (the equations of the two stages and the loads) ->
integrate (the steppers) -> solver -> results -> analysis (fidelity plan, references,
sweeps). No FMI in here, and no file output but the table cache (core/cache.py) and a design
sweep's journal and workers' log (analysis/sweep.py); see conefmu/ for the FMU and the
command line.
"""

from ._version import __version__
from .analysis.fidelity import Plan, plan, simulate
from .analysis.reference import dynamic_amplification, quasi_static, rigid_cone
from .analysis.sweep import Scene, sweep
from .core.cone import Cone
from .core.tables import N_MAX, Tables, get_tables
from .core.wetdry import ModalBasis, frequencies, modal_basis, regime, time_ratio
from .dynamics.motion import ConstantSpeed, FreeDrop, PrescribedSpeed
from .dynamics.wagner import WagnerBreakdown
from .integrate import DEFAULT_METHOD, METHODS
from .results import Result
from .solver import Solver, SolverError

__all__ = ["__version__", "Cone", "Tables", "get_tables", "N_MAX", "ModalBasis",
           "frequencies", "modal_basis", "regime", "time_ratio", "WagnerBreakdown", "Solver",
           "SolverError", "METHODS", "DEFAULT_METHOD", "Result", "simulate",
           "dynamic_amplification", "quasi_static", "rigid_cone", "Plan", "plan", "Scene",
           "sweep", "ConstantSpeed", "PrescribedSpeed", "FreeDrop"]
