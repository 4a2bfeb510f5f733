"""formqp: minimum-energy trajectories for agents that keep a rigid formation.

Every agent is written ``r_i = c + R(θ) d_i``; rigidity then holds by
construction and the energy is a convex quadratic in (c, θ) alone, solved as a
sparse QP with 3 unknowns per time node whatever the number of agents.

The package is layered, imports flowing one way: ``model`` (formation,
constraints, the reduced problem) → ``qp`` (assembly and transforms) →
``solvers`` (backends) → ``recovery`` (Plan, checks) → ``planner``; beside them
``obstacles`` (the geometric modes), ``io`` (scenario files, outputs, figures,
batch runs) and ``bench`` (the comparison report and the baselines).
"""

from .duration import ShortestDuration, shortest_duration
from .errors import (
    ConvergenceError,
    FormationError,
    FormqpError,
    InaccurateSolutionWarning,
    InfeasibleError,
    LargeOutputWarning,
    ScenarioError,
    SolverError,
    SolverUnavailableError,
    UnitsWarning,
)
from .io.export import export, load_plan
from .io.maps import OccupancyMap, load_map
from .io.run import ScenarioResult, run_scenario
from .io.schema import Scenario, load_scenario
from .model.constraints import (
    AgentAcceleration,
    AgentSpeed,
    AngularAcceleration,
    CentroidAcceleration,
    CentroidBox,
    CentroidSpeed,
    Constraint,
    HeadingRange,
    TurnRate,
    Waypoint,
)
from .model.formation import Formation, make_formation
from .model.regions import Corridor, Obstacle, Region
from .model.terrain import Terrain
from .planner import closed_form, plan
from .recovery.info import RouteInfo, SCPInfo
from .recovery.plan import Plan
from .replan import Replanner
from .solvers import available_solvers
from .solvers.base import Solution, Status

__version__ = "0.1.0"

__all__ = [
    "AgentAcceleration",
    "AgentSpeed",
    "AngularAcceleration",
    "CentroidAcceleration",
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
    "LargeOutputWarning",
    "Obstacle",
    "OccupancyMap",
    "Plan",
    "Region",
    "Replanner",
    "RouteInfo",
    "SCPInfo",
    "Scenario",
    "ScenarioError",
    "ScenarioResult",
    "ShortestDuration",
    "Solution",
    "SolverError",
    "SolverUnavailableError",
    "Status",
    "Terrain",
    "TurnRate",
    "UnitsWarning",
    "Waypoint",
    "__version__",
    "available_solvers",
    "closed_form",
    "export",
    "load_map",
    "load_plan",
    "load_scenario",
    "make_formation",
    "plan",
    "run_scenario",
    "shortest_duration",
]
