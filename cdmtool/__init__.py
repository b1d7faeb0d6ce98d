"""cdmtool: plan, stream, simulate and analyze the drive-cable motions of a variable-stiffness
cable-driven manipulator (Zhang et al., Micromachines 2022, 13, 2021)."""

__version__ = "0.1.0"
