"""From a solver's answer to agent paths: trajectories, plans and the checks on them."""
