"""The controller's parameters (the ``[control]`` section of the config).

The paper gives no values for M_d, B_d, K_d. K_d is set per cable a little above the cable's
stiffness k = EA/ℓ (the tension loop M_d s² + B_d s + (K_d − k) needs K_d > k): quasi-statically
the compensation turns a cable of stiffness k into one of k/(1 − k/K_d), so K_d = k/(1 − 1/β)
stiffens every cable β times. The defaults take β from the paper's result, 16.81 mm → 1.96 mm
(β = 8.58), for the default arm's k = 13.62, 12.13, 10.93, 9.95 N/mm (modules 1–4).

Calibration check (Section 5.3, 100 g at the end of the straight arm held by the static map,
g = 9.81): the arm is not stiffened β times, as only its cables are — the links' weight and the
pretension's softening (cdmtool.model.statics) are not. At rest the statics with every cable at
k/(1 − k/K_d) (cdmtool.model.experiments.impedance_end_stiffness) give 16.92 mm → 1.854 mm, a
9.1× stiffer arm, and the closed loop (``cdmtool sim stiffness``) 16.91 mm → 1.85 mm: 5.6 %
below the paper's 1.96 mm, within its ± 15 %, so the defaults keep the paper's β. The β that
gives 1.96 mm exactly is 8.115 (cdmtool.model.experiments.stiffening_for_deflection; the closed
loop then gives 1.956 mm); recalibrate K_d that way after changing the arm.

M_d and B_d were tuned on the simulated arm (closed loop, 100 g at the end of the straight
arm): the admittance's own frequency √(K_d/M_d) ≈ 3.5 rad/s stays well below the arm's
lowest link modes (a few Hz), where the cables' dynamic stiffness exceeds K_d and a lighter M_d
(the first guess, 2e-3) made the loop oscillate; B_d = 8 settles the tension loop
M_d s² + B_d s + (K_d − k) in ≈ 2 s without overshoot. The velocity loop's gains were tuned on
the same plant with the drive's feed-forward (inertia, viscous, Coulomb and screw friction).
"""

from __future__ import annotations

import dataclasses

from cdmtool.model.parameters import CABLES_PER_MODULE, N_CABLES, N_MODULES
from cdmtool.params import check_params, param, positive

#: the stiffening the paper measured: 16.81 mm without impedance control, 1.96 mm with it
PAPER_STIFFENING = 16.81 / 1.96
#: the default arm's cable stiffness EA/ℓ per module (N/mm), ℓ = 812, 912, 1012, 1112 mm
_DEFAULT_CABLE_STIFFNESS = (13.6212, 12.1276, 10.9292, 9.9464)


def _per_cable(values_per_module: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(v for v in values_per_module[:N_MODULES] for _ in range(CABLES_PER_MODULE))


def _stiffening_k_d(beta: float) -> tuple[float, ...]:
    return _per_cable(tuple(round(k / (1.0 - 1.0 / beta), 4) for k in _DEFAULT_CABLE_STIFFNESS))


@dataclasses.dataclass(frozen=True)
class ControlSettings:
    """Position-based impedance control (Section 4, Eqs. 28–37) and the velocity loop."""

    impedance: bool = param(True, "", "impedance compensation on (X_c = X_d + e, Eq. 34) or off "
                            "(plain profile tracking)")
    inertia: tuple[float, ...] = param(
        (1.0,) * N_CABLES, "N·s²/mm", "M_d of Eq. 29 per cable, cables 1–12 (not given by the "
        "paper; tuned on the simulated arm)", minimum=0.0, exclusive=True, length=N_CABLES)
    damping: tuple[float, ...] = param(
        (8.0,) * N_CABLES, "N·s/mm", "B_d of Eq. 29 per cable (not given by the paper; tuned on "
        "the simulated arm)",
        minimum=0.0, exclusive=True, length=N_CABLES)
    stiffness: tuple[float, ...] = param(
        _stiffening_k_d(PAPER_STIFFENING), "N/mm", "K_d of Eq. 29 per cable; must exceed the "
        "cable's stiffness EA/ℓ. Default k/(1 − 1/8.58): stiffens each cable 8.58×, the paper's "
        "16.81 → 1.96 mm", minimum=0.0, exclusive=True, length=N_CABLES)
    tension_filter_s: float = param(0.005, "s", "time constant of the first-order filter of the "
                                    "measured tensions before ΔF (0 = none)", minimum=0.0)
    position_gain: float = param(20.0, "1/s", "velocity loop: commanded velocity per mm of "
                                 "position error X_c − X", minimum=0.0)
    velocity_gain: float = param(10.0, "A·s/mm", "velocity loop: proportional gain, current per "
                                 "mm/s of velocity error", minimum=0.0)
    velocity_integral_gain: float = param(200.0, "A/mm", "velocity loop: integral gain (the "
                                          "integral stops while the current saturates)",
                                          minimum=0.0)
    max_current: float = positive(10.0, "A", "largest current the loop commands (≤ the C610's "
                                  "10 A)", maximum=10.0)

    def __post_init__(self) -> None:
        check_params(self, "control.")
