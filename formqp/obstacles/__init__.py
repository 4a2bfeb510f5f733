"""Obstacles, regions and corridors: a conservative single QP, or exact sequential
convex programming (SCP) whose every step is a QP on the usual backends.

Every agent and the carried body stay inside the protected shape, the convex hull of
the agents and the body. Each region edge, and each obstacle on each interval, gives
one half-plane that every vertex of the shape must keep at both ends of the
interval with the arc's sagitta as margin, which keeps the whole swept shape on its
side between nodes. The modules, in the order a plan passes through them:

- :mod:`~formqp.obstacles.setup`: the problem with its geometry (base QP, protected
  shape, scales), the checks of the fixed start and goal, the starting routes;
- :mod:`~formqp.obstacles.rows`: the half-plane rows and the obstacles' separating
  lines at an iterate;
- :mod:`~formqp.obstacles.step`: the QP of one step, its rows linearised, with the
  named column map :class:`~formqp.obstacles.step.StepColumns`;
- :mod:`~formqp.obstacles.exact`: the SCP loop (trust regions, exact penalty,
  second-order correction, remainder bounds, dense check);
- :mod:`~formqp.obstacles.conservative`: one QP with the shape as a disc;
- :mod:`~formqp.obstacles.searches`: the corridor switch and line-pattern searches;
- :mod:`~formqp.obstacles.modes`: :func:`plan_geometric`, which runs them;
- :mod:`~formqp.obstacles.cells`, :mod:`~formqp.obstacles.graph`,
  :mod:`~formqp.obstacles.routes` and :mod:`~formqp.obstacles.global_mode`: the global
  mode, a route through configuration-space cells polished by the exact mode;
- :mod:`~formqp.obstacles.smooth` and :mod:`~formqp.obstacles.smooth_polish`: smooth
  plans, each interval's Bézier control points in a cell, then the exact mode's steps
  on the smooth problem with the rows on the control points;
- :mod:`~formqp.obstacles.air` and :mod:`~formqp.obstacles.lift`: 3-D formations among
  obstacles and regions with altitude ranges, the same cells in altitude layers,
  polished on separating planes.
"""

from .global_mode import plan_global
from .modes import LOCAL_MODES, plan_geometric
from .setup import GEOMETRIC, STEP_SETTINGS

#: Every mode: "global" (route through cells, then the exact polish), then the local ones.
MODES = ("global", *LOCAL_MODES)

__all__ = ["GEOMETRIC", "LOCAL_MODES", "MODES", "STEP_SETTINGS", "plan_geometric",
           "plan_global"]
