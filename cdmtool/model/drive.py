"""The drives: slider ↔ motor angle ↔ rotor counts and speed (Eqs. 35–36).

A motor turns X = s_c·θ_M/(2π)·l_s (Eq. 35, θ_M the gearbox output angle, s_c the cable's
direction sign); the C610 reports the rotor side (gear ratio 36) in counts and rpm.
"""

from __future__ import annotations

import math

import numpy as np

from cdmtool.model.cables import (
    as_cable_values,
    joints_from_slider_positions,
    slider_positions,
)
from cdmtool.model.parameters import ArmParameters, MotorParameters


def slider_to_motor_angle(slider_mm: object, arm: ArmParameters) -> np.ndarray:
    """Gearbox output angle θ_M (rad) of each cable's motor for slider positions X (Eq. 35)."""
    x = as_cable_values(slider_mm, "slider position")
    m = arm.motor
    return np.asarray(m.direction) * (2.0 * math.pi / m.lead) * x


def motor_angle_to_slider(angle_rad: object, arm: ArmParameters) -> np.ndarray:
    """Slider positions X = s_c·θ_M/(2π)·l_s (mm) of motor output angles θ_M (rad) (Eq. 35)."""
    theta = as_cable_values(angle_rad, "motor angle")
    m = arm.motor
    return np.asarray(m.direction) * (m.lead / (2.0 * math.pi)) * theta


def slider_to_counts(slider_mm: object, arm: ArmParameters) -> np.ndarray:
    """Unwrapped rotor encoder counts of slider positions X (8192 per rotor revolution × 36 per
    output revolution = 294,912 per mm with the defaults), signed, not rounded."""
    x = as_cable_values(slider_mm, "slider position")
    return np.asarray(arm.motor.direction) * arm.motor.counts_per_mm * x


def counts_to_slider(counts: object, arm: ArmParameters) -> np.ndarray:
    """Slider positions (mm) of unwrapped rotor encoder counts."""
    n = as_cable_values(counts, "encoder count")
    return np.asarray(arm.motor.direction) * n / arm.motor.counts_per_mm


def slider_mm_s_per_rpm(motor: MotorParameters) -> np.ndarray:
    """Each cable's slider velocity (mm/s) per rpm of its rotor as the C610 reports it (Eq. 36
    on the rotor side: v = s_c·rpm/(60·gear)·l_s), (cables,)."""
    return np.asarray(motor.direction, dtype=float) * motor.lead / (60.0 * motor.gear_ratio)


def rotor_rpm_to_slider_velocity(rpm: object, arm: ArmParameters) -> np.ndarray:
    """Slider velocity (mm/s) of rotor speeds in rpm (Eq. 36, :func:`slider_mm_s_per_rpm`)."""
    return as_cable_values(rpm, "rotor speed") * slider_mm_s_per_rpm(arm.motor)


def slider_velocity_to_rotor_rpm(velocity_mm_s: object, arm: ArmParameters) -> np.ndarray:
    """Rotor speed (rpm) that moves each slider at the given velocity (mm/s)."""
    v = as_cable_values(velocity_mm_s, "slider velocity")
    m = arm.motor
    return np.asarray(m.direction) * v * 60.0 * m.gear_ratio / m.lead


def motor_angle_to_rotor_counts(angle_rad: object, arm: ArmParameters) -> np.ndarray:
    """Rotor angle within one rotor revolution, 0..8191, as the C610 reports it (bytes 0–1),
    of gearbox output angles θ_M (rad); the rotor turns gear_ratio times the output."""
    theta = as_cable_values(angle_rad, "motor angle")
    m = arm.motor
    turns = np.mod(m.gear_ratio * theta / (2.0 * math.pi), 1.0)
    return np.minimum(np.floor(turns * m.encoder_counts), m.encoder_counts - 1).astype(np.int64)


def motor_speed_to_rotor_rpm(speed_rad_s: object, arm: ArmParameters) -> np.ndarray:
    """Rotor speed (rpm) of gearbox output speeds (rad/s)."""
    w = as_cable_values(speed_rad_s, "motor speed")
    return w * (arm.motor.gear_ratio * 60.0 / (2.0 * math.pi))


def joints_to_motor_angles(q: object, arm: ArmParameters) -> np.ndarray:
    """Motor output angles (rad) of the kinematic map X(q) (see :func:`slider_positions`)."""
    return slider_to_motor_angle(slider_positions(q, arm), arm)


def motor_angles_to_joints(angle_rad: object, arm: ArmParameters, q_start: object = None,
                           tolerance_mm: float = 1e-3) -> np.ndarray:
    """The pose that motor output angles θ_M (rad) hold with rigid cables (inverse of
    :func:`joints_to_motor_angles`)."""
    return joints_from_slider_positions(motor_angle_to_slider(angle_rad, arm), arm, q_start,
                                        tolerance_mm)
