"""actuator_rates: theta and its first three time derivatives along a pose path, against finite
differences of the plain numpy IK (tests/reference_numpy.py)."""

from __future__ import annotations

import numpy as np

from hexapod.models import Model, load_machine
from tests import reference_numpy as rn
from tests.conftest import REF


def test_actuator_rates_match_finite_differences_of_numpy_ik():
    model = Model(load_machine(), backend="vm")
    rng = np.random.default_rng(21)
    for _ in range(10):
        q = REF.home + rng.uniform(-1, 1, 6) * [0.04, 0.04, 0.03, 0.1, 0.1, 0.1]
        dq, ddq, dddq = (rng.normal(size=6) * s for s in (0.2, 2.0, 30.0))
        r = model.num.actuator_rates(q, dq, ddq, dddq)

        def theta(t):
            return rn.ik(q + dq * t + ddq * t**2 / 2 + dddq * t**3 / 6, REF.a, REF.b, REF.l)[0]

        h = 2e-3
        f = {k: theta(k * h) for k in (-3, -2, -1, 0, 1, 2, 3)}
        d1 = (-f[2] + 8 * f[1] - 8 * f[-1] + f[-2]) / (12 * h)
        d2 = (-f[2] + 16 * f[1] - 30 * f[0] + 16 * f[-1] - f[-2]) / (12 * h**2)
        d3 = (-f[3] + 8 * f[2] - 13 * f[1] + 13 * f[-1] - 8 * f[-2] + f[-3]) / (8 * h**3)
        np.testing.assert_allclose(r["theta"], f[0], atol=1e-14)
        np.testing.assert_allclose(r["dtheta"], d1, atol=1e-8)
        np.testing.assert_allclose(r["ddtheta"], d2, atol=1e-5)
        np.testing.assert_allclose(r["dddtheta"], d3, atol=1e-2 * max(1.0, np.abs(d3).max()) * 1e-1)
