"""The controller's parameters (the ``[control]`` section of the config).

The paper gives no values for M_d, B_d, K_d. They are derived from the arm in use
(:mod:`cdmtool.control.design`), so that they follow the model — the default arm or a
calibrated overlay — and never go stale:

- K_d = k·β/(β − 1) per cable, k = EA/ℓ the model's cable stiffness and β = ``stiffening``:
  quasi-statically the compensation turns a cable of stiffness k into one of k/(1 − k/K_d) =
  β·k. The stability margin K_d/k − 1 = 1/(β − 1) is refused below ``min_margin``, at
  k·(1 + u) when the arm gives k an uncertainty u. The default β = 8.58 is set from the
  paper's ratio 16.81/1.96 mm (a calibration to the paper, not a prediction); at rest the
  statics of the model's arm with every cable β times stiffer give 1.854 mm under 100 g, the
  closed loop 1.85 mm (``cdmtool sim stiffness``): the arm stiffens 9.1×, not β×, as the
  links' weight and the pretension's softening are not stiffened.
- M_d and B_d (:mod:`cdmtool.control.design`) from ``settling_time_s``, the 2 % settling time
  4/σ of the tension loop with the arm held, M_d s² + B_d s + (K_d − k) (the slowest the loop
  can be: σ is its slow root's decay rate), and ``damping_ratio``, the damping ratio with the
  arm free, B_d/(2√(K_d·M_d)) (the least damped it can be). The defaults, 20 s and ζ = 1, give
  M_d = 1.02–1.39 N·s²/mm and B_d = 6.8–9.3 N·s/mm (modules 4–1), the held loop's roots −0.2
  and −6.46 1/s and the admittance's own frequency √(K_d/M_d) = 3.3 rad/s on every cable, well
  below the arm's lowest link modes (a few Hz). The margin makes the held loop slow:
  K_d − k = k·margin. Checked on the simulated closed loop (``cdmtool sim stiffness``, which
  settles far sooner, the arm giving way: 16.92 and 1.86 mm against the statics' 16.92 and
  1.854 mm); 15 s gave 16.93 and 1.84 mm, while faster designs rang without end there: 10 s
  with ζ = 1 (M_d = 0.25–0.35), or 3 s with ζ = 1 placed on the held loop instead (M_d ≈ 1,
  B_d ≈ 2.7: a damping ratio of 0.34 with the arm free). The former M_d = 1, B_d = 8 (said to
  settle in ≈ 2 s) settle the held loop in 17–24 s (roots −0.17…−0.23 1/s).
``stiffness``, ``inertia`` and ``damping`` may still be given per cable (explicit values win).
The velocity loop's gains were tuned on the simulated arm with the drive's feed-forward
(inertia, viscous, Coulomb and screw friction).
"""

from __future__ import annotations

import dataclasses

from cdmtool.model.parameters import N_CABLES
from cdmtool.params import check_params, param, positive

#: the stiffening the paper measured: 16.81 mm without impedance control, 1.96 mm with it
PAPER_STIFFENING = 16.81 / 1.96


@dataclasses.dataclass(frozen=True)
class ControlSettings:
    """Position-based impedance control (Section 4, Eqs. 28–37) and the velocity loop."""

    impedance: bool = param(True, "", "impedance compensation on (X_c = X_d + e, Eq. 34) or off "
                            "(plain profile tracking)")
    stiffening: float = param(
        round(PAPER_STIFFENING, 2), "", "β: how many times stiffer the impedance makes each "
        "cable at rest; K_d = k·β/(β − 1) from each cable's k = EA/ℓ of the model in use "
        "(calibrated to the paper's ratio 16.81/1.96 mm)", minimum=1.0, exclusive=True)
    min_margin: float = param(
        0.05, "", "smallest stability margin K_d/k − 1 accepted, at k·(1 + u) with u = "
        "arm.cable_rigidity_rel_uncertainty (5 %: a cable's free length, hence k, changes by "
        "up to 3.2 % within the slider travel, which the model's k = EA/ℓ(0) does not see)",
        minimum=0.0, maximum=10.0)
    stiffness: tuple[float, ...] = param(
        (), "N/mm", "explicit K_d of Eq. 29 per cable, cables 1–12, instead of k·β/(β − 1) "
        "(empty: from control.stiffening); must exceed the cable's k = EA/ℓ by "
        "control.min_margin", minimum=0.0, exclusive=True, length=N_CABLES, empty=True)
    settling_time_s: float = positive(
        20.0, "s", "2 % settling time 4/σ of the tension loop with the arm held, "
        "M_d s² + B_d s + (K_d − k), σ its slow root's decay rate (the slowest the loop can "
        "be): sets M_d and B_d with control.damping_ratio")
    damping_ratio: float = positive(
        1.0, "", "damping ratio ζ = B_d/(2√(K_d·M_d)) of the tension loop with the arm free, "
        "M_d s² + B_d s + K_d (the least damped the loop can be; 1: critically damped)",
        maximum=100.0)
    inertia: tuple[float, ...] = param(
        (), "N·s²/mm", "explicit M_d of Eq. 29 per cable, cables 1–12 (empty: from "
        "control.settling_time_s and control.damping_ratio; give control.damping with it)",
        minimum=0.0, exclusive=True, length=N_CABLES, empty=True)
    damping: tuple[float, ...] = param(
        (), "N·s/mm", "explicit B_d of Eq. 29 per cable, cables 1–12 (empty: from "
        "control.settling_time_s and control.damping_ratio; give control.inertia with it)",
        minimum=0.0, exclusive=True, length=N_CABLES, empty=True)
    tension_filter_s: float = param(0.005, "s", "time constant of the first-order filter of the "
                                    "measured tensions before ΔF (0 = none)", minimum=0.0)
    position_gain: float = param(20.0, "1/s", "velocity loop: commanded velocity per mm of "
                                 "position error X_c − X", minimum=0.0)
    velocity_gain: float = param(10.0, "A·s/mm", "velocity loop: proportional gain, current per "
                                 "mm/s of velocity error", minimum=0.0)
    velocity_integral_gain: float = param(200.0, "A/mm", "velocity loop: integral gain (the "
                                          "integral stops while the current saturates, and "
                                          "on a tick without new feedback)",
                                          minimum=0.0)
    max_current: float = positive(10.0, "A", "largest current the loop commands (≤ the C610's "
                                  "10 A)", maximum=10.0)

    def __post_init__(self) -> None:
        check_params(self, "control.")
