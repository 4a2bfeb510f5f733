"""Independent baselines: the full 2N-state problem and the non-convex reduced problem, by IPOPT."""
