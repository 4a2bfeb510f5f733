"""The reduced problem as a sparse QP: its standard form, assembly and transforms."""
