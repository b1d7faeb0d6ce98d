"""Inner loops of the controller: the single implementation of its per-tick math (Section 4).

:class:`~cdmtool.control.impedance.TensionFilter`, :class:`~cdmtool.control.impedance.
AdmittanceFilter`, :class:`~cdmtool.control.velocity.DriveFeedForward`, :class:`~cdmtool.
control.velocity.VelocityLoop`, :func:`~cdmtool.control.velocity.quantize_current` and
:class:`~cdmtool.control.controller.ImpedanceController` compute through these kernels, and so
does the simulation's compiled chunk of ticks (:mod:`cdmtool.runtime.loop`): the tick that
drives the motors over CAN and the one that drives the simulated arm cannot disagree. Plain
Python over scalars and arrays, in the subset numba compiles (:func:`cdmtool.jit.compiled_module`
compiles them, cached); they write into arrays the caller allocates, allocate nothing and do
not validate input. Each loop runs over the cables, with the operations in the order of the
equations' vectorized form (so the numbers are those of numpy on the same formulas).

A controller is passed as two plain tuples built once by its objects: its parameters
(:data:`PARAMETERS` names them) and its state (:data:`STATE`), arrays updated in place.
"""

from __future__ import annotations

import numpy as np

#: the fields of a controller's parameter tuple, in order
PARAMETERS = ("impedance", "filter_alpha", "b0", "b1", "b2", "a1", "a2", "d0", "k_x", "k_p",
              "k_i_t", "max_current", "direction", "c_viscous", "c_inertia", "friction",
              "inv_friction_speed", "c_coulomb", "c_screw", "c_load")
#: the fields of a controller's state tuple, in order (arrays)
STATE = ("filter_value", "filter_last", "filter_started", "f1", "f2", "e1", "e2", "r1", "r2",
         "compensation", "compensation_rate", "integral", "feedback", "unmeasured", "current",
         "saturated")


def tension_filter(alpha, value, last, started, tension):
    """First-order low-pass y(n) = y(n−1) + α·(x(n) + x(n−1) − 2y(n−1))/2 into ``value``; the
    first sample after a reset (``started[0] == 0``) passes through."""
    n = tension.shape[0]
    if started[0] == 0:
        for c in range(n):
            value[c] = tension[c]
            last[c] = tension[c]
        started[0] = 1
        return
    half = 0.5 * alpha
    for c in range(n):
        tmp = tension[c] + last[c] - value[c] - value[c]
        value[c] += tmp * half
        last[c] = tension[c]


def admittance(b0, b1, b2, a1, a2, d0, f1, f2, e1, e2, r1, r2, tension_error, e, r):
    """One sample of the discrete admittance (Eqs. 31–33) and its rate: ΔF(n) → e(n), ė(n)
    into ``e``, ``r``; the histories (ΔF, e, ė at n−1 and n−2) shift."""
    for c in range(tension_error.shape[0]):
        df = tension_error[c]
        # e(n) = b0·ΔF(n) + b1·ΔF(n−1) + b2·ΔF(n−2) − a1·e(n−1) − a2·e(n−2)
        ec = b0[c] * df + b1[c] * f1[c] + b2[c] * f2[c] - a1[c] * e1[c] - a2[c] * e2[c]
        # ė(n) = d0·(ΔF(n) − ΔF(n−2)) − a1·ė(n−1) − a2·ė(n−2)
        rc = (df - f2[c]) * d0[c] - a1[c] * r1[c] - a2[c] * r2[c]
        f2[c], f1[c] = f1[c], df
        e2[c], e1[c] = e1[c], ec
        r2[c], r1[c] = r1[c], rc
        e[c], r[c] = ec, rc


def feed_forward(direction, c_viscous, c_inertia, friction, inv_friction_speed, c_coulomb,
                 c_screw, c_load, velocity, tension, acceleration, use_acceleration, out):
    """The drive model's current (A) for a cable velocity, tension and acceleration
    (:class:`~cdmtool.control.velocity.DriveFeedForward`, whose coefficients these are)."""
    for c in range(velocity.shape[0]):
        i = velocity[c] * c_viscous
        if use_acceleration:
            i += acceleration[c] * c_inertia
        if friction:
            s = min(max(velocity[c] * inv_friction_speed, -1.0), 1.0)
            i += s * (c_coulomb + abs(tension[c]) * c_screw)
        i += tension[c] * c_load
        out[c] = i * direction[c]


def velocity_loop(k_x, k_p, k_i_t, max_current, x_command, v_command, x, v, measured, feed,
                  integral, feedback, unmeasured, current, saturated):
    """PI velocity control with a position term, given the feed-forward ``feed`` (A):
    i = i_ff + k_p·e_v + ∫k_i·e_v, e_v = v_c + k_x·(X_c − X) − v, clamped to ±max_current; the
    integral stops while the output is saturated and the error pushes it further.

    ``measured[c]`` (nonzero): X and v of cable c are a new reading (its motor's feedback
    frame came since the last tick). Where they are not, the feedback part k_p·e_v + ∫ is
    held at its last measured value (``feedback``), only i_ff follows the command, and the
    tick is counted in ``unmeasured[c]``: a stale X or v is not an error to act on again, and
    integrating it would wind the current up for as long as the frames stay away."""
    for c in range(x.shape[0]):
        if measured[c]:
            err = (x_command[c] - x[c]) * k_x + v_command[c] - v[c]
            i = err * k_p + feed[c] + integral[c]
            sat = abs(i) > max_current
            step = 0.0 if (sat and err * i > 0.0) else err * k_i_t
            integral[c] += step
            i += step
            feedback[c] = err * k_p + integral[c]
        else:
            i = feed[c] + feedback[c]
            sat = abs(i) > max_current
            unmeasured[c] += 1
        saturated[c] = sat
        current[c] = min(max(i, -max_current), max_current)


def quantize(current, counts):
    """Currents (A) as the C610 takes them: counts of 1 mA, rounded, clamped to ±10000."""
    for c in range(current.shape[0]):
        counts[c] = min(max(np.rint(current[c] * 1000.0), -10000.0), 10000.0)


def controller_tick(p, s, x_desired, v_desired, x, v, measured, tension, tension_desired,
                    a_desired, use_acceleration, x_command, v_command, tension_error,
                    compensation, current, counts, feed):
    """One tick of the impedance controller for every cable (see
    :meth:`~cdmtool.control.controller.ImpedanceController.tick`): filter, ΔF, the admittance
    (Eqs. 31–34, 37) when impedance is on, the velocity loop, the int16 command. ``p`` and
    ``s`` are the tuples of :data:`PARAMETERS` and :data:`STATE`; ``feed`` is scratch."""
    (impedance, alpha, b0, b1, b2, a1, a2, d0, k_x, k_p, k_i_t, max_current, direction,
     c_viscous, c_inertia, friction, inv_fs, c_coulomb, c_screw, c_load) = p
    (value, last, started, f1, f2, e1, e2, r1, r2, e, r, integral, feedback, unmeasured,
     loop_current, saturated) = s
    tension_filter(alpha, value, last, started, tension)
    n = x.shape[0]
    for c in range(n):
        tension_error[c] = value[c] - tension_desired[c]
    if impedance:
        admittance(b0, b1, b2, a1, a2, d0, f1, f2, e1, e2, r1, r2, tension_error, e, r)
        for c in range(n):
            compensation[c] = e[c]
            x_command[c] = x_desired[c] + e[c]
            v_command[c] = v_desired[c] + r[c]
    else:
        for c in range(n):
            x_command[c] = x_desired[c]
            v_command[c] = v_desired[c]
    feed_forward(direction, c_viscous, c_inertia, friction, inv_fs, c_coulomb, c_screw,
                 c_load, v_command, value, a_desired, use_acceleration, feed)
    velocity_loop(k_x, k_p, k_i_t, max_current, x_command, v_command, x, v, measured, feed,
                  integral, feedback, unmeasured, loop_current, saturated)
    for c in range(n):
        current[c] = loop_current[c]
    quantize(loop_current, counts)
