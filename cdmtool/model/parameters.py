"""The tendon arm's parameters (Section 2, Table 1, Eq. 35) and their flat arrays.

Frames (see docs/arm-model.md): the base frame's origin is the centre of universal joint 1,
+x runs along the straight arm (horizontal), +z is up (gravity is −z), +y = z × x. The D-H
frames follow Table 1 with the standard convention T_i = Rz(θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i):
joint 1 is a yaw (about z), joint 2 a pitch (positive θ2 lifts the arm), and the modules are
yaw-pitch / pitch-yaw / yaw-pitch / pitch-yaw. At θ = 0 the arm is straight and its end point
is at (4L, 0, 0).

Link u (1..4, of length L) follows universal joint u; its *link frame* is the D-H frame 2u
turned by Rx(−Σα) so that at θ = 0 every link frame is parallel to the base frame (frame 0 is
the base's link frame). Cable holes are placed in link frames, at an angle φ in the y–z plane
measured from +y toward +z (φ = 90° is the top of the straight arm).

Units inside: mm, N, kg, s, radians (the motor's torques are in N·m, as on its datasheet).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import numpy as np

from cdmtool.errors import InputError
from cdmtool.params import check_finite, check_params, param, positive

#: standard gravity [m/s²]: the default g of every load (the paper's 100 g weighs 0.981 N)
GRAVITY_M_S2 = 9.81

#: the RM2006's largest radial load (N, paper Section 2.1): no cable may be allowed more
MOTOR_RADIAL_LOAD_N = 495.0

N_MODULES = 4


N_JOINTS = 2 * N_MODULES


CABLES_PER_MODULE = 3


N_CABLES = CABLES_PER_MODULE * N_MODULES


#: D-H twist angles α_i of Table 1 (rad); a = [0, L, 0, L, …], d = 0.
DH_ALPHA = tuple(math.radians(x) for x in (90.0, 0.0, -90.0, 0.0, 90.0, 0.0, -90.0, 0.0))


#: how a pose becomes slider positions (:func:`cdmtool.model.poses.slider_travel`)
SLIDER_MAPS = ("static", "kinematic")

#: the paper's "yaw-pitch / pitch-yaw / yaw-pitch / pitch-yaw" order (what each joint does at θ = 0)
JOINT_KINDS = ("yaw", "pitch", "pitch", "yaw", "yaw", "pitch", "pitch", "yaw")


def _default_hole_angles() -> tuple[float, ...]:
    """90° + 30°·(m − 1) + {0, 120, 240}° for modules m = 1..4, in [0°, 360°)."""
    return tuple(float((90 + 30 * m + k) % 360) for m in range(N_MODULES) for k in (0, 120, 240))


@dataclasses.dataclass(frozen=True)
class MotorParameters:
    """One cable's drive: RM2006 motor (36:1) + C610 + lead screw + slider (Eq. 35).

    The slider position X of a cable (mm) is positive when the slider pulls the cable in;
    X = direction·θ_M/(2π)·lead, θ_M the gearbox output angle.
    """

    gear_ratio: float = positive(36.0, "", "gearbox reduction rotor:output of the M2006 P36 "
                                 "(DJI M2006 P36 datasheet: 36:1 planetary gearbox)")
    encoder_counts: int = positive(8192, "counts/rev", "rotor encoder counts per rotor revolution "
                                   "(DJI C610 user guide: rotor angle 0–8191 in feedback "
                                   "bytes 0–1)")
    lead: float = positive(1.0, "mm/rev", "lead screw lead l_s: slider travel per output "
                           "revolution (paper, Eq. 35)")
    direction: tuple[float, ...] = param(
        (1.0,) * N_CABLES, "", "per-cable sign (+1 or −1) of slider motion X per positive motor "
        "rotation, cables 1–12 (assumed +1 until the wiring is known)",
        minimum=-1.0, maximum=1.0, length=N_CABLES)
    torque_constant: float = positive(0.18, "N·m/A", "torque per ampere of C610 current at the "
                                      "gearbox output (DJI M2006 P36 datasheet; the value public "
                                      "RoboMaster drivers use)")
    rotor_inertia: float = positive(1.0e-6, "kg·m²", "moment of inertia of the motor rotor, on the "
                                    "rotor side (reflected ×gear_ratio² at the output; assumed)")
    viscous_friction: float = param(0.034, "N·m·s/rad", "viscous friction at the gearbox output, "
                                    "lumping back-EMF and damping; 10 A then gives the 500 rpm "
                                    "no-load output speed (assumed)", minimum=0.0)
    coulomb_friction: float = param(0.03, "N·m", "load-independent Coulomb friction at the "
                                    "output: the gearbox and the screw's bearings (assumed); the "
                                    "screw's thread adds screw_friction·screw_radius·T",
                                    minimum=0.0)
    screw_friction: float = positive(0.15, "", "friction coefficient μ of the lead screw's thread "
                                     "(assumed: steel screw in a lubricated bronze nut, μ = "
                                     "0.1–0.2). The thread's friction torque μ·r_s·T grows with the "
                                     "cable's tension T, and exceeds the tension's back-driving "
                                     "torque T·l_s/2π when μ > tan λ = l_s/(2π·r_s): the screw "
                                     "self-locks, so zero current holds any tension (required)")
    screw_radius: float = positive(2.7, "mm", "mean (pitch) radius r_s of the lead screw's thread "
                                   "(assumed: an M6×1 single-start screw, pitch diameter 5.35 mm, "
                                   "which gives the 1 mm lead)")
    max_current: float = positive(10.0, "A", "largest current the C610 accepts (DJI C610 user "
                                  "guide: −10000…10000 = −10…10 A); commands are clamped to it")

    def __post_init__(self) -> None:
        check_params(self, "arm.motor.")
        lead_angle = self.lead / (2.0 * math.pi * self.screw_radius)
        if self.screw_friction <= lead_angle:
            raise InputError(f"arm.motor.screw_friction {self.screw_friction:g} does not lock the "
                             f"screw: a self-locking screw needs μ > tan λ = lead/(2π·screw_radius)"
                             f" = {lead_angle:.3g}")
        for i, s in enumerate(self.direction):
            if s not in (-1.0, 1.0):
                raise InputError(f"arm.motor.direction[{i}] (cable {i + 1:02d}) must be +1 or −1 "
                                 f"(got {s:g})")

    @property
    def counts_per_mm(self) -> float:
        """Rotor encoder counts per mm of slider travel (294,912 with the defaults)."""
        return self.encoder_counts * self.gear_ratio / self.lead


@dataclasses.dataclass(frozen=True)
class ArmParameters:
    """The arm: geometry, masses, joint limits, cables and motors (docs/arm-model.md).

    Frames: the base frame's origin is the centre of universal joint 1, +x runs along the
    straight arm (horizontal), +z is up (gravity −z), +y = z × x; D-H table of Table 1
    (a = 0, L, 0, L, …; α = 90°, 0, −90°, 0, …); at θ = 0 the arm is straight with its end at
    (4L, 0, 0). Joints: yaw-pitch / pitch-yaw / yaw-pitch / pitch-yaw; a positive pitch lifts
    the arm. Cable c belongs to module ⌈c/3⌉, crosses universal joints 1 … ⌈c/3⌉ and is
    anchored on that module. Hole angles are measured in each link's frame (parallel to the
    base frame when straight) in its y–z plane from +y toward +z. Slider position X > 0 pulls
    a cable in.

    The defaults are the paper's prototype where the paper gives a value (Table 1, Eq. 35,
    Section 5.3); the rest is assumed, and the cables' axial rigidity is calibrated so that
    100 g at the end of the straight arm deflects it by 16.81 mm (Section 5.3).
    """

    link_length: float = positive(100.0, "mm", "L of Table 1: distance between the centres of "
                                  "consecutive universal joints, and from joint 4 to the end "
                                  "point (assumed: the paper gives no value); at most 10 m, as "
                                  "the cable lengths lose their digits for absurd sizes",
                                  maximum=10_000.0)
    disc_offset: float = positive(6.0, "mm", "distance along the link axis from a universal "
                                  "joint's centre to the cable disc on either side of it (assumed)")
    hole_radius: float = positive(12.0, "mm", "distance of the cable holes from the link axis "
                                  "(assumed); at most 1 m", maximum=1000.0)
    hole_angles_deg: tuple[float, ...] = param(
        _default_hole_angles(), "°", "angle of each cable's hole, cables 1–12, in the link frame's "
        "y–z plane from +y toward +z (90° = top of the straight arm); each module's 3 cables are "
        "120° apart and each module is turned 30° from the previous (assumed)",
        minimum=-360.0, maximum=360.0, length=N_CABLES)
    routing_length: float = param(800.0, "mm", "free length of each cable from its slider to the "
                                  "base disc (assumed); it softens the cable (stiffness EA/length);"
                                  " at most 100 m", minimum=0.0, maximum=100_000.0)
    link_masses: tuple[float, ...] = param(
        (0.05,) * N_MODULES, "kg", "mass of links 1–4, each with its discs and joint parts "
        "(assumed)", minimum=0.0, exclusive=True, length=N_MODULES)
    link_com: tuple[float, ...] = param(
        (50.0,) * N_MODULES, "mm", "distance of each link's centre of mass from its proximal "
        "universal joint centre along the link axis, links 1–4 (assumed L/2); > 0, as a link "
        "whose mass sits on its joint centre leaves the mass matrix singular",
        minimum=0.0, exclusive=True, length=N_MODULES)
    link_inertia: tuple[float, ...] = param(
        (41.7,) * N_MODULES, "kg·mm²", "moment of inertia of each link about a transverse axis "
        "through its centre of mass, links 1–4 (assumed: a 100 mm, 50 g rod, m·L²/12); only the "
        "dynamics use it; > 0, as a link without inertia leaves the mass matrix singular",
        minimum=0.0, exclusive=True, length=N_MODULES)
    joint_limits_deg: tuple[float, ...] = param(
        (35.0,) * N_JOINTS, "°", "symmetric limit ±value of joints 1–8 (assumed; both angles of "
        "a universal joint at 35° bend it by 48°, short of the 53° where the cable holes on the "
        "inside of the bend meet)",
        minimum=0.0, exclusive=True, maximum=90.0, length=N_JOINTS)
    joint_damping: tuple[float, ...] = param(
        (50.0,) * N_JOINTS, "N·mm·s/rad", "viscous damping of joints 1–8 (assumed; only the "
        "dynamics use it); > 0: the dynamics solve (M + h·D)·q̇ = …, which an undamped joint "
        "without inertia makes singular", minimum=0.0, exclusive=True, length=N_JOINTS)
    cable_rigidity: float = positive(
        11060.4, "N", "axial rigidity EA of a cable, lumping the cable, tension sensor and slider "
        "compliance; a cable of free length ℓ (routing + its straight path through the arm) has "
        "stiffness EA/ℓ. Calibrated with the other defaults so that 100 g at the end of the "
        "straight arm (sliders at 0, g = 9.81 m/s²) deflects it 16.81 mm (Section 5.3); "
        "recalibrate after changing the arm (cdmtool.model.statics.calibrate_cable_rigidity)")
    cable_rigidity_rel_uncertainty: tuple[float, ...] = param(
        (0.0,) * N_CABLES, "", "relative uncertainty u of each cable's stiffness k = EA/ℓ, "
        "cables 1–12 (e.g. the half-width of a calibration's confidence interval over its value;"
        " 0: k taken as exact): the impedance's stability margin must hold at k·(1 + u) "
        "(control.min_margin)", minimum=0.0, maximum=1.0, length=N_CABLES)
    cable_rigidity_scale: tuple[float, ...] = param(
        (1.0,) * N_CABLES, "", "per-cable factor on cable_rigidity, cables 1–12: cable c has EA = "
        "cable_rigidity·cable_rigidity_scale[c] (1 = the lumped EA; `cdmtool analyze calibrate` "
        "writes it when a run's logs tell the cables apart)", minimum=0.0, exclusive=True,
        maximum=100.0, length=N_CABLES)
    pretension: float = param(20.0, "N", "tension of every cable with the sliders at X = 0 and the "
                              "arm straight (assumed)", minimum=0.0)
    slider_travel: float = positive(25.0, "mm", "each slider moves within ±slider_travel of "
                                    "X = 0, its position with the arm straight and the cables at "
                                    "the pretension; moves and slider positions beyond it are "
                                    "refused (ASSUMED until the lead screws' travel is measured; "
                                    "the example jobs stay within 20 mm)")
    max_tension: float = positive(MOTOR_RADIAL_LOAD_N, "N", "largest tension a drive can hold "
                                  "(at most the motor's maximum radial load, 495 N, paper "
                                  "Section 2.1): holding sliders keep the cables below it, an "
                                  "equilibrium above it is warned about, a run stops above it",
                                  maximum=MOTOR_RADIAL_LOAD_N)
    motor: MotorParameters = MotorParameters()

    def __post_init__(self) -> None:
        check_params(self, "arm.")
        if 2.0 * self.disc_offset >= self.link_length:
            raise InputError(f"arm.disc_offset {self.disc_offset:g} mm must be less than half of "
                             f"arm.link_length {self.link_length:g} mm (two discs per link)")
        for u, c in enumerate(self.link_com):
            if c > self.link_length:
                raise InputError(f"arm.link_com[{u}] {c:g} mm lies beyond the link "
                                 f"(arm.link_length {self.link_length:g} mm)")
        if self.max_tension <= self.pretension:
            raise InputError(f"arm.max_tension {self.max_tension:g} N must exceed arm.pretension "
                             f"{self.pretension:g} N")
        meet = self.holes_meet_bend
        for u, bend in enumerate(universal_joint_bends(self.joint_limits)):
            if bend >= meet:
                raise InputError(
                    f"arm.joint_limits_deg: universal joint {u + 1} (joints {2 * u + 1}, "
                    f"{2 * u + 2}) bends up to {math.degrees(bend):.3g}° within its limits, but "
                    f"the cable holes on the inside of the bend meet at "
                    f"2·atan(disc_offset/hole_radius) = {math.degrees(meet):.3g}°")
        seen: dict[float, int] = {}
        for c, phi in enumerate(self.hole_angles_deg):
            key = round(phi % 360.0, 9) % 360.0
            if key in seen:
                raise InputError(f"arm.hole_angles_deg: cables {seen[key] + 1:02d} and {c + 1:02d} "
                                 f"share the hole at {phi:g}°")
            seen[key] = c

    @property
    def joint_limits(self) -> np.ndarray:
        """Symmetric joint limits ±value (rad), shape (8,)."""
        return np.radians(np.asarray(self.joint_limits_deg, dtype=float))

    @property
    def holes_meet_bend(self) -> float:
        """Bend of a universal joint (rad) at which the two holes of a cable on the inside of
        the bend meet, 2·atan(disc_offset/hole_radius): the cable model ends there."""
        return 2.0 * math.atan(self.disc_offset / self.hole_radius)

    @property
    def reach(self) -> float:
        """Distance of the end point from the base origin when straight, 4L (mm)."""
        return N_MODULES * self.link_length

    @functools.cached_property
    def arrays(self) -> ArmArrays:
        """The parameters as flat arrays (mm, N, kg, s, rad), by name."""
        return _pack(self)

    @functools.cached_property
    def kernel_arrays(self) -> tuple:
        """:attr:`arrays` as the plain tuple the compiled kernels take (numba reads a plain
        tuple's type faster than a named one's: ~2 µs less per call)."""
        return tuple(self.arrays)


def motor_speed_limit(motor: MotorParameters) -> float:
    """The fastest the slider can move (mm/s): the motor's no-load output speed at the C610's
    largest current, where the torque k_t·I_max is all spent on friction,
    ω = (k_t·I_max − τ_Coulomb)/b (rad/s at the output), X' = ω/2π·l_s (Eq. 36).
    With the M2006 defaults: 497 rpm, 8.29 mm/s (its datasheet: 500 rpm no-load)."""
    omega = (motor.torque_constant * motor.max_current - motor.coulomb_friction) \
        / motor.viscous_friction if motor.viscous_friction > 0 else math.inf
    return omega / (2.0 * math.pi) * motor.lead


def check_slider_travel(x: object, arm: ArmParameters, what: str = "slider position") -> np.ndarray:
    """``x`` (mm) as a float array if every slider stays within ±``arm.slider_travel`` of X = 0,
    else :class:`InputError` naming the first cable beyond it, its value and the travel.

    ``x``: slider positions or displacements from X = 0, one per cable along the last axis
    (cables 01, 02, … in order; fewer than 12 is allowed), any number of leading axes (samples).
    """
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = a.reshape(1)
    if a.shape[-1] > N_CABLES:
        raise InputError(f"{what}s: {a.shape[-1]} values given, the arm has {N_CABLES} cables")
    check_finite(a, lambda i: f"{what} of cable {i[-1] + 1:02d}")
    travel = arm.slider_travel
    beyond = np.abs(a) > travel
    if beyond.any():
        index = tuple(int(i) for i in np.argwhere(beyond)[0])
        raise InputError(f"{what} of cable {index[-1] + 1:02d} is {a[index]:g} mm, beyond the "
                         f"slider travel ±{travel:g} mm (arm.slider_travel)")
    return a


def cable_module(cable: int) -> int:
    """Module m = ⌈c/3⌉ that cable c (1..12) belongs to and is anchored on."""
    return (cable - 1) // CABLES_PER_MODULE + 1


def universal_joint_bends(q: object) -> np.ndarray:
    """Angle (rad) between link u − 1 and link u of each universal joint u = 1..4, (4,):
    acos(cos θ_a·cos θ_b) for its two joint angles."""
    pairs = np.asarray(q, dtype=float).reshape(N_MODULES, 2)
    return np.arccos(np.clip(np.cos(pairs[:, 0]) * np.cos(pairs[:, 1]), -1.0, 1.0))


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


#: rotation from link frame u (0 = base .. 4) to D-H frame 2u: Rx(−Σα_i, i ≤ 2u)
LINK_TO_DH = np.array([_rot_x(-a) for a in np.concatenate([[0.0], np.cumsum(DH_ALPHA)[1::2]])])


class ArmArrays(NamedTuple):
    """ArmParameters as plain arrays for :mod:`cdmtool.model.kernels` (mm, N, kg, s, rad)."""

    dh_a: np.ndarray            # (8,) D-H a_i (mm)
    dh_alpha: np.ndarray        # (8,) D-H α_i (rad)
    dh_d: np.ndarray            # (8,) D-H d_i (mm)
    hole_proximal: np.ndarray   # (4, 12, 3) hole on the disc before joint u, in D-H frame 2(u−1)
    hole_distal: np.ndarray     # (4, 12, 3) hole on the disc after joint u, in D-H frame 2u
    cable_module: np.ndarray    # (12,) int: module m of each cable (1..4)
    cable_fixed: np.ndarray     # (12,) mm: routing + segments inside links (independent of q)
    cable_straight: np.ndarray  # (12,) mm: l_c(0)
    cable_stiffness: np.ndarray  # (12,) N/mm: EA / l_c(0)
    pretension: float           # N
    com: np.ndarray             # (4, 3) centre of mass of link u in D-H frame 2u (mm)
    link_mass: np.ndarray       # (4,) kg
    link_inertia: np.ndarray    # (4,) kg·mm²
    joint_damping: np.ndarray   # (8,) N·mm·s/rad
    direction: np.ndarray       # (12,) ±1
    lead: float                 # mm per output revolution
    torque_constant: float      # N·m/A at the output
    output_inertia: float       # kg·m², rotor inertia reflected to the output
    viscous_friction: float     # N·m·s/rad at the output
    coulomb_friction: float     # N·m at the output, load-independent
    screw_friction_per_n: float  # N·m at the output per N of tension: μ·r_s (m)
    max_current: float          # A


def _pack(arm: ArmParameters) -> ArmArrays:
    L, e, r = arm.link_length, arm.disc_offset, arm.hole_radius
    phi = np.radians(np.asarray(arm.hole_angles_deg, dtype=float))
    ring = np.stack([np.zeros_like(phi), r * np.cos(phi), r * np.sin(phi)], axis=1)  # (12, 3)
    before = ring + np.array([-e, 0.0, 0.0])                           # in link frame u − 1
    after = ring + np.array([-L + e, 0.0, 0.0])                        # in link frame u
    hole_proximal = np.einsum("uij,cj->uci", LINK_TO_DH[:-1], before)
    hole_distal = np.einsum("uij,cj->uci", LINK_TO_DH[1:], after)
    module = np.array([cable_module(c) for c in range(1, N_CABLES + 1)], dtype=np.int64)
    fixed = arm.routing_length + (module - 1) * (L - 2.0 * e)
    straight = fixed + module * 2.0 * e
    com = np.array([[c - L, 0.0, 0.0] for c in arm.link_com])
    m = arm.motor
    return ArmArrays(
        dh_a=np.array([0.0, L] * N_MODULES), dh_alpha=np.asarray(DH_ALPHA), dh_d=np.zeros(N_JOINTS),
        hole_proximal=np.ascontiguousarray(hole_proximal),
        hole_distal=np.ascontiguousarray(hole_distal),
        cable_module=module, cable_fixed=fixed, cable_straight=straight,
        cable_stiffness=arm.cable_rigidity * np.asarray(arm.cable_rigidity_scale) / straight, pretension=float(arm.pretension),
        com=com, link_mass=np.asarray(arm.link_masses, dtype=float),
        link_inertia=np.asarray(arm.link_inertia, dtype=float),
        joint_damping=np.asarray(arm.joint_damping, dtype=float),
        direction=np.asarray(m.direction, dtype=float), lead=float(m.lead),
        torque_constant=float(m.torque_constant),
        output_inertia=float(m.rotor_inertia * m.gear_ratio ** 2),
        viscous_friction=float(m.viscous_friction), coulomb_friction=float(m.coulomb_friction),
        screw_friction_per_n=float(m.screw_friction * m.screw_radius * 1e-3),
        max_current=float(m.max_current),
    )
