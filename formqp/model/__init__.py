"""The problem as data: the formation, its constraints and the reduced problem on a time grid."""
