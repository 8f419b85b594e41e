"""The safety layer's common tick (every vehicle flying on a fresh setpoint) takes a short
path in ``guard``; it must give exactly what the general case gives."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.kernel.safety import FLY, _guard, guard, initial_guard
from feswarm.kernel.scenario import Safety

LIMITS = Safety()
LO, HI = np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.5])
COORD = st.floats(-6, 6)


@settings(max_examples=200, deadline=None)
@given(start=st.lists(st.tuples(COORD, COORD, COORD), min_size=1, max_size=12),
       jump=st.floats(0, 3), seed=st.integers(0, 2**31), t=st.floats(0, 100))
def test_the_short_path_is_the_general_case(start, jump, seed, t):
    rng = np.random.default_rng(seed)
    state = initial_guard(np.clip(np.array(start), LO, HI), t - 0.005)
    # Targets inside the box, on its faces, outside it; steps below and above the limit.
    wanted = np.array(start) + rng.normal(0, jump, (len(start), 3))
    fresh = np.ones(len(start), dtype=bool)
    measured = state.commanded + 0.01
    kw = dict(t=t, dt=0.005, wanted=wanted, fresh=fresh, measured=measured, lo=LO,
              limits=LIMITS, estop=False)
    fast = guard(state, hi=HI, **kw)
    general = _guard(state, lo_s=LO + LIMITS.margin_m, hi_s=HI - LIMITS.margin_m, **kw)
    assert fast[2] == general[2] == []
    np.testing.assert_array_equal(fast[1], general[1])
    for a, b in zip(fast[0], general[0]):
        np.testing.assert_array_equal(a, b)
    assert (fast[0].mode == FLY).all()
