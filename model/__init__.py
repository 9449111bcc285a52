"""conefmu's physics: water entry of an elastic conical shell (Wagner theory, normal modes).

No FMI and no file output in here; see conefmu/ for the FMU and the command line.
"""

from ._version import __version__
from .cone import Cone
from .tables import Tables, get_tables, N_MAX
from .wetdry import ModalBasis, frequencies, modal_basis, regime, time_ratio
from .impact import WagnerBreakdown
from .solver import Solver, SolverError
from .integrators import METHODS, DEFAULT_METHOD
from .simulate import Result, simulate
from .reference import dynamic_amplification, quasi_static, rigid_cone
from .fidelity import Plan, plan
from .sweep import Scene, sweep

__all__ = ["__version__", "Cone", "Tables", "get_tables", "N_MAX", "ModalBasis",
           "frequencies", "modal_basis", "regime", "time_ratio", "WagnerBreakdown", "Solver",
           "SolverError", "METHODS", "DEFAULT_METHOD", "Result", "simulate",
           "dynamic_amplification", "quasi_static", "rigid_cone", "Plan", "plan", "Scene",
           "sweep"]
