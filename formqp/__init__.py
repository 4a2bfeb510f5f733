"""formqp: minimum-energy trajectories for agents that keep a rigid formation.

Every agent is written ``r_i = c + R(θ) d_i``; rigidity then holds by
construction and the energy is a convex quadratic in (c, θ) alone, solved as a
sparse QP with 3 unknowns per time node whatever the number of agents.
"""

from .constraints import (
    AgentSpeed,
    CentroidBox,
    CentroidSpeed,
    Constraint,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from .errors import (
    FormationError,
    FormqpError,
    InfeasibleError,
    SolverError,
    SolverUnavailableError,
)
from .formation import Formation, make_formation
from .plan import Plan
from .planner import InaccurateSolutionWarning, closed_form, plan
from .regions import Corridor, Obstacle, Region
from .scenario import Scenario, ScenarioError, ScenarioResult, load_scenario, run_scenario
from .scp import ConvergenceError, SCPInfo
from .solvers import available_solvers
from .solvers.base import Solution, Status

__version__ = "0.1.0"

__all__ = [
    "AgentSpeed",
    "CentroidBox",
    "CentroidSpeed",
    "Constraint",
    "ConvergenceError",
    "Corridor",
    "Formation",
    "FormationError",
    "FormqpError",
    "HeadingRange",
    "InaccurateSolutionWarning",
    "InfeasibleError",
    "Obstacle",
    "Plan",
    "Region",
    "SCPInfo",
    "Scenario",
    "ScenarioError",
    "ScenarioResult",
    "Solution",
    "SolverError",
    "SolverUnavailableError",
    "Status",
    "TurnRate",
    "Waypoint",
    "__version__",
    "available_solvers",
    "closed_form",
    "load_scenario",
    "make_formation",
    "plan",
    "run_scenario",
]
