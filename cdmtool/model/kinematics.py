"""Forward kinematics of the tendon arm (Table 1, Eqs. 1–2); frames in
:mod:`cdmtool.model.parameters`.
"""

from __future__ import annotations

import math

import numpy as np

from cdmtool.errors import InputError
from cdmtool.model import engine
from cdmtool.model.parameters import LINK_TO_DH, N_JOINTS, N_MODULES, ArmParameters
from cdmtool.params import check_finite


def as_joints(q: object, arm: ArmParameters | None = None, *, batch: bool = False) -> np.ndarray:
    """Joint angles as a float array of shape (8,) (or (n, 8) with ``batch``), finite.

    With ``arm``, also checks the joint limits. Raises :class:`InputError` naming the joint.
    """
    a = np.asarray(q, dtype=float)
    ok_shape = a.shape == (N_JOINTS,) or (batch and a.ndim == 2 and a.shape[1] == N_JOINTS)
    if not ok_shape:
        if a.ndim <= 1:
            raise InputError(f"give {N_JOINTS} joint angles (got {a.size})")
        wanted = f"(n, {N_JOINTS})" if batch else f"({N_JOINTS},)"
        raise InputError(f"joint angles must have shape {wanted} (got {a.shape})")
    rows = a.reshape(-1, N_JOINTS)
    check_finite(rows, lambda i: f"joint {i[1] + 1} angle")
    if arm is not None:
        limit = arm.joint_limits
        out = np.abs(rows) > limit * (1.0 + 1e-12)
        if out.any():
            k, j = np.argwhere(out)[0]
            raise InputError(f"joint {j + 1} angle {math.degrees(rows[k, j]):.4g}° is outside its "
                             f"limits ±{arm.joint_limits_deg[j]:g}°")
    return a


def check_joints(q: object, arm: ArmParameters) -> np.ndarray:
    """Joint angles (rad) of a commanded pose: 8 finite values within the joint limits.

    Returns them as a float array of shape (8,); raises :class:`InputError` naming the joint
    and its value in degrees.
    """
    return as_joints(q, arm)


def forward_kinematics(q: object, arm: ArmParameters) -> np.ndarray:
    """D-H frames 0..8 in the base frame (Eqs. 1–2), shape (9, 4, 4) (or (n, 9, 4, 4)), mm.

    Frame 2u's origin is the end of link u (the centre of universal joint u + 1, frame 8's
    is the end point). Accepts any finite angles (equilibria may lie outside the limits).
    """
    qs = as_joints(q, batch=True)
    rows = qs.reshape(-1, N_JOINTS)
    out = np.empty((rows.shape[0], N_JOINTS + 1, 4, 4))
    engine.kernels().dh_frames_batch(np.ascontiguousarray(rows), arm.kernel_arrays, out)
    engine.check_finite_result("D-H frame", out)
    return out.reshape(qs.shape[:-1] + (N_JOINTS + 1, 4, 4))


def end_point(q: object, arm: ArmParameters) -> np.ndarray:
    """Position of the arm's end (origin of D-H frame 8) in the base frame, mm: (3,) or (n, 3)."""
    return forward_kinematics(q, arm)[..., -1, :3, 3]


def link_frames(q: object, arm: ArmParameters) -> np.ndarray:
    """Link frames 0 (base) .. 4 in the base frame, (5, 4, 4) mm; parallel to the base at θ = 0."""
    frames = forward_kinematics(q, arm)[..., ::2, :, :]
    fix = np.zeros((N_MODULES + 1, 4, 4))
    fix[:, :3, :3] = LINK_TO_DH
    fix[:, 3, 3] = 1.0
    return frames @ fix
