"""Obstacles, regions and corridors: the geometric constraints' planning modes."""

from .scp import GEOMETRIC, MODES, STEP_SETTINGS, plan_geometric

__all__ = ["GEOMETRIC", "MODES", "STEP_SETTINGS", "plan_geometric"]
