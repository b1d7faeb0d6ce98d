"""Analysis of runs on arrays (no I/O): velocity-error bands, stiffness (Eq. 38), reports."""
