"""Inner loops of the arm model: the single implementation of its geometry.

Every public function of :mod:`cdmtool.model.parameters`, :mod:`~cdmtool.model.cables`,
:mod:`~cdmtool.model.ik`, :mod:`~cdmtool.model.statics` and :mod:`~cdmtool.model.dynamics`
computes through these kernels, so the kinematics, the cable model, the potential energy and
the dynamics cannot disagree. They are plain Python in the subset numba compiles (scalar loops,
no objects): :mod:`cdmtool.model.engine` runs them interpreted (no start-up cost, for
single-shot work) or compiled (for the 1 kHz dynamics and long batches). The entry points take the parameters as the plain tuple
``arm.kernel_arrays`` (numba types a plain tuple faster than a named one) and rebuild the
:class:`~cdmtool.model.parameters.ArmArrays` inside; they write into arrays the caller allocates and do
not validate input.

Frames are kept as rotations ``rot`` (n+1, 3, 3) and origins ``pos`` (n+1, 3) of D-H frames
0..n in the base frame (mm). Joint i (0-based) turns about the z axis of frame i through its
origin, so a point p carried by the links after joint i moves by z_i × (p − o_i) per radian.

Units: mm, N, kg, s, rad; joint torques in N·mm, motor torques in N·m, inertia of links in
kg·mm² (so M·q̈ = 1000·τ), of motors in kg·m².
"""

from __future__ import annotations

import math

import numpy as np

from cdmtool.model.parameters import ArmArrays

#: N·mm → kg·mm²/s²
_TORQUE_SCALE = 1000.0


def _chain(q, arr, rot, pos):
    """D-H frames 0..n (Eqs. 1–2): T_i = Rz(θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i), chained from the base."""
    for i in range(3):
        for j in range(3):
            rot[0, i, j] = 1.0 if i == j else 0.0
        pos[0, i] = 0.0
    for k in range(q.shape[0]):
        ct, st = math.cos(q[k]), math.sin(q[k])
        ca, sa = math.cos(arr.dh_alpha[k]), math.sin(arr.dh_alpha[k])
        a, d = arr.dh_a[k], arr.dh_d[k]
        for i in range(3):
            r0, r1, r2 = rot[k, i, 0], rot[k, i, 1], rot[k, i, 2]
            rot[k + 1, i, 0] = r0 * ct + r1 * st
            rot[k + 1, i, 1] = (r1 * ct - r0 * st) * ca + r2 * sa
            rot[k + 1, i, 2] = (r0 * st - r1 * ct) * sa + r2 * ca
            pos[k + 1, i] = pos[k, i] + a * (r0 * ct + r1 * st) + r2 * d


def _to_base(rot, pos, f, p):
    """Point p given in frame f, in base coordinates."""
    x = pos[f, 0] + rot[f, 0, 0] * p[0] + rot[f, 0, 1] * p[1] + rot[f, 0, 2] * p[2]
    y = pos[f, 1] + rot[f, 1, 0] * p[0] + rot[f, 1, 1] * p[1] + rot[f, 1, 2] * p[2]
    z = pos[f, 2] + rot[f, 2, 0] * p[0] + rot[f, 2, 1] * p[1] + rot[f, 2, 2] * p[2]
    return x, y, z


def _velocity(rot, pos, i, x, y, z):
    """Velocity of point (x, y, z) per radian of joint i: z_i × (p − o_i)."""
    zx, zy, zz = rot[i, 0, 2], rot[i, 1, 2], rot[i, 2, 2]
    vx, vy, vz = x - pos[i, 0], y - pos[i, 1], z - pos[i, 2]
    return zy * vz - zz * vy, zz * vx - zx * vz, zx * vy - zy * vx


def _cables(rot, pos, arr, lengths, jac):
    """Cable lengths (mm) and their Jacobian ∂l/∂q (mm/rad), exact.

    Across universal joint u the cable is straight from its hole on the disc before the joint
    (on link u − 1) to its hole on the disc after it (on link u); only joint u's two angles
    change that distance, by n·(z_i × (D − o_i)) per radian, n the unit vector P → D.
    """
    jac[:, :] = 0.0
    for c in range(lengths.shape[0]):
        total = arr.cable_fixed[c]
        for u in range(arr.cable_module[c]):
            px, py, pz = _to_base(rot, pos, 2 * u, arr.hole_proximal[u, c])
            dx, dy, dz = _to_base(rot, pos, 2 * u + 2, arr.hole_distal[u, c])
            ex, ey, ez = dx - px, dy - py, dz - pz
            dist = math.sqrt(ex * ex + ey * ey + ez * ez)
            total += dist
            if dist == 0.0:  # the holes meet (far past any joint limit): no direction
                continue
            for i in range(2 * u, 2 * u + 2):
                vx, vy, vz = _velocity(rot, pos, i, dx, dy, dz)
                jac[c, i] = (ex * vx + ey * vy + ez * vz) / dist
        lengths[c] = total


def _point_jacobian(rot, pos, n, x, y, z, jac):
    """∂p/∂q (3, joints) of a point carried by frame n (joints ≥ n do not move it)."""
    jac[:, :] = 0.0
    for i in range(n):
        vx, vy, vz = _velocity(rot, pos, i, x, y, z)
        jac[0, i], jac[1, i], jac[2, i] = vx, vy, vz


def _potential(q, slider, arr, weight, force, rot, pos, lengths, jac, tension, grad):
    """Total potential energy V (N·mm) and its gradient ∂V/∂q (N·mm/rad); fills tensions (N).

    V = Σ_c max(0, T_c)²/(2 k_c) + Σ_u w_u z_u − F·p_end, with
    T_c = T_pre + k_c (l_c(q) − l_c(0) + X_c): the cables hold the arm by −Jᵀ·T, gravity pulls
    each link's centre of mass (weights w_u in N), F is the force on the end point (N).
    """
    _chain(q, arr, rot, pos)
    _cables(rot, pos, arr, lengths, jac)
    nq = q.shape[0]
    grad[:] = 0.0
    energy = 0.0
    for c in range(lengths.shape[0]):
        k = arr.cable_stiffness[c]
        t = arr.pretension + k * (lengths[c] - arr.cable_straight[c] + slider[c])
        if t > 0.0:
            energy += 0.5 * t * t / k
            for i in range(nq):
                grad[i] += t * jac[c, i]
        else:
            t = 0.0
        tension[c] = t
    for u in range(weight.shape[0]):
        f = 2 * u + 2
        gx, gy, gz = _to_base(rot, pos, f, arr.com[u])
        energy += weight[u] * gz
        for i in range(f):
            grad[i] += weight[u] * _velocity(rot, pos, i, gx, gy, gz)[2]
    tx, ty, tz = pos[nq, 0], pos[nq, 1], pos[nq, 2]
    energy -= force[0] * tx + force[1] * ty + force[2] * tz
    for i in range(nq):
        vx, vy, vz = _velocity(rot, pos, i, tx, ty, tz)
        grad[i] -= force[0] * vx + force[1] * vy + force[2] * vz
    return energy


def _mass_matrix(rot, pos, arr, end_mass, mass):
    """Joint-space mass matrix (kg·mm²) of the links (mass at the centre of mass, transverse
    inertia about it, none about the link axis) and of a point mass at the end point."""
    nq = mass.shape[0]
    mass[:, :] = 0.0
    vel = np.empty((nq, 3))
    for u in range(arr.link_mass.shape[0] + 1):
        f = 2 * u + 2 if u < arr.link_mass.shape[0] else nq
        if u < arr.link_mass.shape[0]:
            gx, gy, gz = _to_base(rot, pos, f, arr.com[u])
            m, inertia = arr.link_mass[u], arr.link_inertia[u]
        else:
            gx, gy, gz = pos[nq, 0], pos[nq, 1], pos[nq, 2]
            m, inertia = end_mass, 0.0
        for i in range(f):
            vel[i, 0], vel[i, 1], vel[i, 2] = _velocity(rot, pos, i, gx, gy, gz)
        for i in range(f):
            along_i = rot[i, 0, 2] * rot[f, 0, 0] + rot[i, 1, 2] * rot[f, 1, 0] \
                + rot[i, 2, 2] * rot[f, 2, 0]
            for j in range(i + 1):
                along_j = rot[j, 0, 2] * rot[f, 0, 0] + rot[j, 1, 2] * rot[f, 1, 0] \
                    + rot[j, 2, 2] * rot[f, 2, 0]
                zz = rot[i, 0, 2] * rot[j, 0, 2] + rot[i, 1, 2] * rot[j, 1, 2] \
                    + rot[i, 2, 2] * rot[j, 2, 2]
                vv = vel[i, 0] * vel[j, 0] + vel[i, 1] * vel[j, 1] + vel[i, 2] * vel[j, 2]
                value = m * vv + inertia * (zz - along_i * along_j)
                mass[i, j] += value
                if i != j:
                    mass[j, i] += value


def _solve_spd(a, b, x):
    """x = a⁻¹ b for a symmetric positive definite a (Cholesky; a is overwritten)."""
    n = b.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        a[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / a[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= a[i, k] * x[k]
        x[i] = s / a[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= a[k, i] * x[k]
        x[i] = s / a[i, i]


def dh_frames_batch(qs, params, out):
    """Homogeneous D-H frames (n, 9, 4, 4) of poses qs (n, 8)."""
    arr = ArmArrays(*params)
    nq = qs.shape[1]
    rot, pos = np.empty((nq + 1, 3, 3)), np.empty((nq + 1, 3))
    for p in range(qs.shape[0]):
        _chain(qs[p], arr, rot, pos)
        for f in range(nq + 1):
            for i in range(3):
                for j in range(3):
                    out[p, f, i, j] = rot[f, i, j]
                out[p, f, i, 3] = pos[f, i]
                out[p, f, 3, i] = 0.0
            out[p, f, 3, 3] = 1.0


def cables_batch(qs, params, lengths, jac):
    """Cable lengths (n, 12) and Jacobians (n, 12, 8) of poses qs (n, 8)."""
    arr = ArmArrays(*params)
    nq = qs.shape[1]
    rot, pos = np.empty((nq + 1, 3, 3)), np.empty((nq + 1, 3))
    for p in range(qs.shape[0]):
        _chain(qs[p], arr, rot, pos)
        _cables(rot, pos, arr, lengths[p], jac[p])


def end_point_jacobian(q, params, point, jac):
    """End point (3,) mm and its Jacobian (3, 8) mm/rad."""
    arr = ArmArrays(*params)
    nq = q.shape[0]
    rot, pos = np.empty((nq + 1, 3, 3)), np.empty((nq + 1, 3))
    _chain(q, arr, rot, pos)
    point[0], point[1], point[2] = pos[nq, 0], pos[nq, 1], pos[nq, 2]
    _point_jacobian(rot, pos, nq, pos[nq, 0], pos[nq, 1], pos[nq, 2], jac)


def potential(q, slider, params, weight, force, tension, grad):
    """Potential energy (N·mm), its gradient (8,) and the tensions (12,) at pose q."""
    arr = ArmArrays(*params)
    nq, nc = q.shape[0], slider.shape[0]
    rot, pos = np.empty((nq + 1, 3, 3)), np.empty((nq + 1, 3))
    lengths, jac = np.empty(nc), np.empty((nc, nq))
    return _potential(q, slider, arr, weight, force, rot, pos, lengths, jac, tension, grad)


def potential_hessian(q, slider, params, weight, force, step, tension, grad, hess):
    """Like :func:`potential`, plus the Hessian (8, 8) in N·mm/rad² by central differences of
    the analytic gradient with a step of ``step`` rad (symmetrized)."""
    arr = ArmArrays(*params)
    nq, nc = q.shape[0], slider.shape[0]
    rot, pos = np.empty((nq + 1, 3, 3)), np.empty((nq + 1, 3))
    lengths, jac = np.empty(nc), np.empty((nc, nq))
    g_plus, g_minus, qq = np.empty(nq), np.empty(nq), q.copy()
    for j in range(nq):
        qq[j] = q[j] + step
        _potential(qq, slider, arr, weight, force, rot, pos, lengths, jac, tension, g_plus)
        qq[j] = q[j] - step
        _potential(qq, slider, arr, weight, force, rot, pos, lengths, jac, tension, g_minus)
        qq[j] = q[j]
        for i in range(nq):
            hess[i, j] = (g_plus[i] - g_minus[i]) / (2.0 * step)
    for i in range(nq):
        for j in range(i):
            s = 0.5 * (hess[i, j] + hess[j, i])
            hess[i, j], hess[j, i] = s, s
    return _potential(q, slider, arr, weight, force, rot, pos, lengths, jac, tension, grad)


def mass_matrix(q, params, end_mass, mass):
    """Joint-space mass matrix (8, 8) in kg·mm² at pose q, with ``end_mass`` kg at the end."""
    arr = ArmArrays(*params)
    nq = q.shape[0]
    rot, pos = np.empty((nq + 1, 3, 3)), np.empty((nq + 1, 3))
    _chain(q, arr, rot, pos)
    _mass_matrix(rot, pos, arr, end_mass, mass)


def simulate_work(nq, nc):
    """The arrays :func:`simulate` works in, kept by its caller between calls: frames,
    cable lengths and Jacobian, gradient, right-hand side, mass matrix, sliders, and the
    potential of the state the last period ended in (its tensions, and the point it was
    computed at: a flag, q, X, the link weights and the end force)."""
    return (np.empty((nq + 1, 3, 3)), np.empty((nq + 1, 3)), np.empty(nc), np.empty((nc, nq)),
            np.empty(nq), np.empty(nq), np.empty((nq, nq)), np.empty(nc), np.empty(nc),
            np.zeros(1 + nq + nc + 7))


def _potential_kept(key, q, slider, weight, force):
    """Whether the work arrays hold the potential at (q, X, weights, end force)."""
    if key[0] != 1.0:
        return False
    i = 1
    for values in (q, slider, weight, force):
        for j in range(values.shape[0]):
            if key[i] != values[j]:
                return False
            i += 1
    return True


def _keep_potential(key, q, slider, weight, force):
    """Mark the work arrays' potential as the one at (q, X, weights, end force)."""
    key[0] = 1.0
    i = 1
    for values in (q, slider, weight, force):
        for j in range(values.shape[0]):
            key[i] = values[j]
            i += 1


def simulate(state, currents, params, load, dt, substeps, record, out, work):
    """Advance the arm and its motors by len(currents) control periods of dt seconds.

    state (updated in place) = [q (8) rad | q̇ (8) rad/s | θ (12) motor output angles, rad |
    ω (12) output speeds, rad/s]; load = [link weights (4) N | end force (3) N | end mass kg];
    currents (n, 12) in A, held for a period each and clamped to ±max_current. Each period
    takes ``substeps`` semi-implicit Euler steps of h = dt/substeps:

    * links: (M + h·D) q̇⁺ = M q̇ − h·∂V/∂q (damping implicit), q⁺ = q + h·q̇⁺ (velocity-product
      terms neglected);
    * motors: J ω̇ = K_t·i − b·ω − (τ_c + μ·r_s·T)·sign(ω) − s_c·T·l_s/(2π), viscous friction
      implicit, Coulomb friction (the gearbox's τ_c plus the screw thread's μ·r_s·T, in
      proportion to the tension) as a bounded impulse: a motor sticks while the drive and the
      cable's pull together cannot overcome it, so the self-locking screw holds at zero current;
    * sliders X = s_c·θ·l_s/(2π) (Eq. 35), tensions from the cables' stretch.

    Writes [q | X | T] after each period into the rows of ``record`` (n, 8 + 12 + 12) and
    [T (12) | end point (3) | last clamped currents (12)] of the final state into ``out``.
    ``work``: :func:`simulate_work`'s arrays, kept between calls with the same ``params``:
    the potential computed at the state a period ends in (for its tensions) is the one its
    next period's first step needs, so that step takes it from there, in this call or the
    next (the same numbers: the same inputs).
    Returns −1; or, without touching anything, the flat index of the first current that is
    not finite; or −2 − n if the state stopped being finite in period n (the caller restores it).
    """
    arr = ArmArrays(*params)
    nq, nc = arr.dh_a.shape[0], arr.cable_module.shape[0]
    for n in range(currents.shape[0]):
        for c in range(nc):
            if not math.isfinite(currents[n, c]):
                return n * nc + c
    q, qd = state[:nq], state[nq:2 * nq]
    theta, omega = state[2 * nq:2 * nq + nc], state[2 * nq + nc:]
    weight, force, end_mass = load[:-4], load[-4:-1], load[-1]
    tension, point, applied = out[:nc], out[nc:nc + 3], out[nc + 3:]
    rot, pos, lengths, jac, grad, rhs, mass, slider, kept_tension, key = work
    h = dt / substeps
    to_mm = arr.lead / (2.0 * math.pi)
    to_nm = arr.lead * 1e-3 / (2.0 * math.pi)
    inertia, viscous = arr.output_inertia, arr.viscous_friction
    for n in range(currents.shape[0]):
        for step in range(substeps):
            for c in range(nc):
                slider[c] = arr.direction[c] * theta[c] * to_mm
            if step == 0 and _potential_kept(key, q, slider, weight, force):
                for c in range(nc):
                    tension[c] = kept_tension[c]
            else:
                key[0] = 0.0
                _potential(q, slider, arr, weight, force, rot, pos, lengths, jac, tension, grad)
            _mass_matrix(rot, pos, arr, end_mass, mass)
            for i in range(nq):
                s = 0.0
                for j in range(nq):
                    s += mass[i, j] * qd[j]
                rhs[i] = s - h * _TORQUE_SCALE * grad[i]
                mass[i, i] += h * _TORQUE_SCALE * arr.joint_damping[i]
            _solve_spd(mass, rhs, qd)
            for i in range(nq):
                q[i] += h * qd[i]
            for c in range(nc):
                current = min(max(currents[n, c], -arr.max_current), arr.max_current)
                applied[c] = current
                torque = arr.torque_constant * current - arr.direction[c] * tension[c] * to_nm
                free = (inertia * omega[c] + h * torque) / (inertia + h * viscous)
                holding = arr.coulomb_friction + arr.screw_friction_per_n * tension[c]
                stick = h * holding / (inertia + h * viscous)
                if abs(free) <= stick:
                    omega[c] = 0.0
                else:
                    omega[c] = free - math.copysign(stick, free)
                theta[c] += h * omega[c]
        for c in range(nc):
            slider[c] = arr.direction[c] * theta[c] * to_mm
        key[0] = 0.0
        check = _potential(q, slider, arr, weight, force, rot, pos, lengths, jac, tension, grad)
        for i in range(nq):
            check += qd[i]
        for c in range(nc):
            check += omega[c]
        if not math.isfinite(check):
            return -2 - n
        _keep_potential(key, q, slider, weight, force)
        for c in range(nc):
            kept_tension[c] = tension[c]
        for i in range(nq):
            record[n, i] = q[i]
        for c in range(nc):
            record[n, nq + c] = slider[c]
            record[n, nq + nc + c] = tension[c]
    if currents.shape[0] == 0:
        for c in range(nc):
            slider[c] = arr.direction[c] * theta[c] * to_mm
        key[0] = 0.0
        _potential(q, slider, arr, weight, force, rot, pos, lengths, jac, tension, grad)
    for i in range(3):
        point[i] = pos[nq, i]
    return -1
