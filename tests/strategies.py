"""Hypothesis strategies and fixtures shared by the planner and arm-model tests."""

import numpy as np
from hypothesis import assume, strategies as st

from cdmtool.model.parameters import ArmParameters
from cdmtool.planning.limits import MoveLimits

#: the prototype's arm (the config's defaults)
ARM = ArmParameters()


def joint_poses(scale: float = 1.0):
    """Poses within (scale ×) the default joint limits."""
    limit = ARM.joint_limits * scale
    return st.lists(st.floats(-1.0, 1.0), min_size=8, max_size=8).map(
        lambda u: np.asarray(u) * limit)

RATES = (250.0, 500.0, 1000.0, 2000.0)


@st.composite
def limits(draw, symmetric: bool = False, jerk_symmetric: bool = False) -> MoveLimits:
    k_a = 1.0 if symmetric else draw(st.floats(0.25, 4.0))
    k_j = 1.0 if (symmetric or jerk_symmetric) else draw(st.floats(0.25, 4.0))
    return MoveLimits(
        v_max=draw(st.floats(0.5, 20.0)),
        a_max=draw(st.floats(2.0, 100.0)),
        j_max=draw(st.floats(20.0, 2000.0)),
        k_a=k_a,
        k_j=k_j,
    )


def displacement(max_mm: float = 60.0, rest: bool = True):
    """Signed cable displacements (mm) over every decade up to ``max_mm``: exactly 0 (a resting
    cable, unless ``rest`` is false), below 1e-3 mm, up to 1 mm, and up to ``max_mm``."""
    parts = [st.floats(1e-9, 1e-3), st.floats(1e-3, 1.0), st.floats(1.0, max_mm)]
    magnitude = st.one_of(*([st.just(0.0)] if rest else []), *parts)
    return st.tuples(magnitude, st.booleans()).map(lambda t: -t[0] if t[1] else t[0])


@st.composite
def limits_and_rate(draw, **kw):
    lim = draw(limits(**kw))
    rate = draw(st.sampled_from(RATES))
    assume(min(lim.a_max / lim.j_max, lim.a_dec / lim.j_dec) >= 1.0 / rate)
    return lim, rate
