"""Figures (cdmtool.io.figures): a hue per module, a style per cable within it, the limits
drawn dashed, peaks with units clear of the data, the limits in the title."""

import colorsys

import matplotlib.pyplot as plt
import numpy as np
import pytest

from cdmtool.io.figures import LIMIT_STYLE, cable_style, draw_profiles
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.limits import MoveLimits


def hue(colour) -> float:
    return colorsys.rgb_to_hsv(*colour[:3])[0]


def test_each_module_has_its_own_hue_and_each_cable_its_shade_and_style():
    styles = {c: cable_style(c) for c in range(1, 13)}
    module_hues = [hue(styles[3 * m + 1]["color"]) for m in range(4)]
    gaps = np.abs(np.subtract.outer(module_hues, module_hues))
    gaps = np.minimum(gaps, 1 - gaps)[~np.eye(4, dtype=bool)]
    assert gaps.min() > 0.05  # tab20 gave cables 01/02 and 07/08 near-identical colours
    for m in range(4):
        cables = [styles[3 * m + k] for k in (1, 2, 3)]
        assert max(abs(hue(c["color"]) - module_hues[m]) for c in cables) < 0.02
        assert len({c["color"] for c in cables}) == 3
        assert len({c["linestyle"] for c in cables}) == 3
        assert "--" not in {c["linestyle"] for c in cables}  # dashes are the limits'
    # equal values stay visible: a later module draws narrower over an earlier one
    assert styles[1]["linewidth"] > styles[4]["linewidth"] > styles[7]["linewidth"] \
        > styles[10]["linewidth"]


@pytest.fixture(scope="module")
def figure():
    limits = MoveLimits(v_max=6.0, a_max=20.0, j_max=200.0, k_a=2.0, k_j=1.5)
    profile = convolution_profile(np.array([5.0, 5.0, -2.0, 1.0]), limits, 1000.0, "phase",
                                  4.0)
    fig = draw_profiles([profile], limits, "4-cable move", suppress_hz=4.0)
    yield fig
    plt.close(fig)


def test_the_limits_are_dashed_lines_at_both_signs(figure):
    velocity, acceleration, jerk = figure.axes[:3]

    def limit_levels(ax):
        return sorted({line.get_ydata()[0] for line in ax.get_lines()
                       if line.get_linestyle() == LIMIT_STYLE["linestyle"]})

    assert limit_levels(velocity) == [-6.0, 6.0]
    assert limit_levels(acceleration) == [-20.0, -10.0, 10.0, 20.0]  # a_max/K_a = 10
    assert limit_levels(jerk) == pytest.approx([-200.0, -200 / 1.5, 200 / 1.5, 200.0])


def test_the_title_states_every_limit_and_the_suppression(figure):
    title = figure.get_suptitle()
    for text in ("4-cable move", "v_max 6 mm/s", "a_max 20 mm/s²", "j_max 200 mm/s³",
                 "K_a 2", "K_j 1.5", "suppressing 4 Hz"):
        assert text in title


def test_peaks_have_units_and_sit_above_the_data(figure):
    velocity, acceleration, jerk = figure.axes[:3]
    for ax, unit in ((velocity, "mm/s"), (acceleration, "mm/s²"), (jerk, "mm/s³")):
        label = ax.get_title(loc="right")
        assert label.startswith("peak ") and label.endswith(" " + unit)
        assert not [t for t in ax.texts if "peak" in t.get_text()]  # nothing on the traces


def test_the_legend_names_every_cable_and_the_limits(figure):
    labels = [t.get_text() for t in figure.legends[0].get_texts()]
    assert labels == ["cable 01", "cable 02", "cable 03", "cable 04", "limits"]
