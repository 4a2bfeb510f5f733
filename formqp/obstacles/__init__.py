"""Obstacles, regions and corridors: a conservative single QP, or exact sequential
convex programming (SCP) whose every step is a QP on the usual backends.

from .global_mode import plan_global
from .modes import MODES as LOCAL_MODES
from .modes import plan_geometric
from .setup import GEOMETRIC, STEP_SETTINGS

#: Every mode: "global" (route through cells, then the exact polish), then the local ones.
MODES = ("global", *LOCAL_MODES)

__all__ = ["GEOMETRIC", "LOCAL_MODES", "MODES", "STEP_SETTINGS", "plan_geometric",
           "plan_global"]
