"""Poses to slider positions: the static and the kinematic map, and moves between poses.

The kinematic map X(q) = l(0) − l(q) keeps every cable at its pretension; the static map
(:func:`holding_slider_positions`) makes q the arm's equilibrium under its weight.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.errors import InputError, ModelError
from cdmtool.model.cables import cable_lengths_and_jacobian, slider_positions
from cdmtool.model.ik import IKResult, as_point, inverse_kinematics
from cdmtool.model.kinematics import as_joints
from cdmtool.model.parameters import (
    GRAVITY_M_S2,
    N_CABLES,
    N_JOINTS,
    SLIDER_MAPS,
    ArmParameters,
    check_slider_travel,
)
from cdmtool.model.statics import Potential, end_force
from cdmtool.params import check_nonnegative


def holding_slider_positions(arm: ArmParameters, q: object, load_g: float = 0.0,
                             gravity: float = GRAVITY_M_S2, end_force_n: object = None, *,
                             min_tension: float = 2.0) -> np.ndarray:
    """Slider positions X (mm, (12,)) whose equilibrium is pose q (rad) under the given loads.

    The kinematic map X(q) = l(0) − l(q) keeps every cable at the pretension, but then the
    pretension's torque Jᵀ·T_pre (zero only for the straight arm) bends a bent arm further and
    gravity sags it. Here the tensions balance every joint, Jᵀ·T = −(gravity and end-force
    torques), staying as close to the pretension as they can (least squares) with every cable
    between ``min_tension`` N and ``arm.max_tension`` (the 4 tension distributions 12 cables
    leave free over 8 joints are used for that); X then gives those tensions at q. Whether q is
    a *stable* equilibrium is up to the arm (high tensions buckle it):
    :func:`static_equilibrium` from q tells. Raises :class:`ModelError` if no such tensions
    exist.
    """
    joints = np.ascontiguousarray(as_joints(q, arm))
    floor = check_nonnegative("min_tension", min_tension, "N")
    force = end_force(load_g, gravity, end_force_n)
    lengths, jac = cable_lengths_and_jacobian(joints, arm)
    a = arm.arrays
    # the weights' and end force's joint torques: V's gradient less the cables' part
    loaded = Potential(arm, np.zeros(N_CABLES), force, float(gravity)).value(joints)[1]
    bare = Potential(arm, np.zeros(N_CABLES), np.zeros(3), 0.0).value(joints)[1]
    external = loaded - bare
    pre = np.full(N_CABLES, a.pretension)
    tension = pre - jac @ np.linalg.solve(jac.T @ jac, jac.T @ pre + external)
    ceiling = arm.max_tension
    if tension.min() < floor or tension.max() > ceiling:
        # add the least internal tension (a null-space combination N·z, orthogonal to the
        # least-squares change) that brings every cable within bounds: min |z|² s.t.
        # floor ≤ T + N·z ≤ ceiling
        null = np.linalg.svd(jac)[0][:, N_JOINTS:]
        bounds = np.concatenate([null, -null])
        from scipy.optimize import minimize  # rarely needed, and slow to import

        fit = minimize(lambda z: float(z @ z), np.zeros(null.shape[1]), jac=lambda z: 2.0 * z,
                       method="SLSQP", constraints=[{
                           "type": "ineq", "jac": lambda z: bounds,
                           "fun": lambda z: np.concatenate([tension + null @ z - floor,
                                                            ceiling - tension - null @ z])}])
        lifted = tension + null @ fit.x
        slack = 1e-6 * ceiling
        if not (lifted.min() >= floor - slack and lifted.max() <= ceiling + slack):
            worst = int(np.argmax(np.maximum(floor - tension, tension - ceiling)))
            raise ModelError(f"the cables cannot hold this pose with every tension within "
                             f"{floor:g}–{ceiling:g} N (cable {worst + 1:02d} would need "
                             f"{tension[worst]:.3g} N)")
        tension = np.clip(lifted, floor, ceiling)
    return (tension - a.pretension) / a.cable_stiffness - (lengths - a.cable_straight)


def slider_travel(arm: ArmParameters, q_to: object, q_from: object = None,
                  mapping: str = "static", gravity: float = GRAVITY_M_S2) -> np.ndarray:
    """Slider displacements (mm, (12,)) that take the arm from pose q_from (default straight)
    to q_to (rad), positive pulls a cable in. ``static`` holds each pose in equilibrium under
    the arm's weight (:func:`holding_slider_positions`); ``kinematic`` keeps every cable at the
    pretension, X(q) = l(0) − l(q), and lets the pretension bend the arm further than q."""
    start = np.zeros(N_JOINTS) if q_from is None else q_from
    return (pose_slider_positions(arm, q_to, mapping, gravity)
            - pose_slider_positions(arm, start, mapping, gravity))


def pose_slider_positions(arm: ArmParameters, q: object, mapping: str = "static",
                          gravity: float = GRAVITY_M_S2) -> np.ndarray:
    """Slider positions X (mm, (12,)) of pose q (rad) by ``mapping`` (see :func:`slider_travel`)."""
    if mapping not in SLIDER_MAPS:
        raise InputError(f"the slider map must be one of {', '.join(SLIDER_MAPS)} "
                         f"(got {mapping!r})")
    if mapping == "kinematic":
        return slider_positions(q, arm)
    return holding_slider_positions(arm, q, gravity=gravity)


@dataclasses.dataclass(frozen=True)
class PoseMove:
    """A move of the arm between two poses, as slider displacements (rad, mm)."""

    from_joints: np.ndarray
    to_joints: np.ndarray
    #: the end point asked for, when the pose came from inverse kinematics (mm)
    target: np.ndarray | None
    mapping: str
    #: slider displacements (mm, (12,)) from the first pose to the second
    displacements: np.ndarray
    #: how inverse kinematics reached the target, when there was one
    ik: IKResult | None = None

    def summary(self) -> dict:
        return {
            "from_joints_deg": np.degrees(self.from_joints).tolist(),
            "to_joints_deg": np.degrees(self.to_joints).tolist(),
            "target_mm": None if self.target is None else self.target.tolist(),
            "slider_map": self.mapping,
        }


def start_pose(arm: ArmParameters, from_joints: object = None) -> np.ndarray:
    """The pose a pose move starts from (rad): ``from_joints`` within the joint limits, or
    straight."""
    return np.zeros(N_JOINTS) if from_joints is None else as_joints(from_joints, arm)


def pose_move(arm: ArmParameters, to_joints: object = None, to_point: object = None,
              from_joints: object = None, mapping: str = "static",
              gravity: float = GRAVITY_M_S2) -> PoseMove:
    """The slider displacements that take the arm from ``from_joints`` (rad, default straight)
    to ``to_joints``, or to the pose that puts the end point on ``to_point`` (mm, by inverse
    kinematics from the start pose); see :func:`slider_travel` for ``mapping``."""
    if (to_joints is None) == (to_point is None):
        raise InputError("give the pose to reach as joint angles or as an end point (one of them)")
    start = start_pose(arm, from_joints)
    target = None if to_point is None else as_point(to_point)
    ik = None if target is None else inverse_kinematics(target, arm, start)
    goal = as_joints(to_joints, arm) if ik is None else ik.joints
    ends = []
    for name, q in (("start", start), ("target", goal)):
        # both ends must be within the travel of X = 0, not only their difference
        ends.append(check_slider_travel(pose_slider_positions(arm, q, mapping, gravity), arm,
                                        f"at the {name} pose, the slider displacement"))
    return PoseMove(start, goal, target, mapping, ends[1] - ends[0], ik)
