"""The other solvers of the same OCP (the baselines of benchmarks/bench_solvers.py): HPIPM on the
RTI's QP against a tight OSQP solve, fatrop on the NMPC's NLP against IPOPT."""

from __future__ import annotations

import math

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from hexapod.controller.mpc import NMPC, IpoptSolver
from hexapod.controller.nlp_fatrop import FatropSolver
from hexapod.controller.ocp import OCP
from hexapod.controller.qp_hpipm import HpipmQP
from hexapod.controller.settings import MPCSettings
from hexapod.models import Model, load_machine


@pytest.fixture(scope="module")
def problem():
    """A short-horizon OCP at roll 30 deg with the reference at 36 deg: the pressure-angle limit
    (45 deg, near 32 deg of roll) is active."""
    model = Model(load_machine())
    ocp = OCP(model, MPCSettings(horizon=8))
    nm = NMPC(model, ocp.settings, "rti", ocp=ocp)
    x_hat = np.r_[0.0, 0.0, 0.40, math.radians(30.0), 0, 0, np.zeros(6)]
    q_ref = np.tile(np.r_[0.0, 0.0, 0.40, math.radians(36.0), 0, 0], (ocp.N + 1, 1))
    Q_g = nm.gravity_compensation(x_hat[:6])
    qvec = ocp.cost_vector(q_ref, np.zeros_like(q_ref), Q_g)
    return model, ocp, x_hat, qvec, ocp.initial_guess(x_hat, Q_g)


def test_hpipm_solves_the_rti_qp_as_a_tight_osqp_solve(problem):
    """The scaled QP of OCP.qp_values at a guess: HPIPM in its stage form (dynamics rows
    multiplied by G_k^-1, the acceleration cost and the last stage's rows substituted) gives the
    solution of a cold OSQP solve at 1e-10 (polished) of the QP as OCP lays it out, from its own
start and from the guess."""
    _, ocp, x_hat, qvec, guess = problem
    Ax, l, u, E = ocp.qp_values(guess)
    init = ocp.rows_init
    l[init] = u[init] = x_hat * E[init]
    D = ocp.D
    q = qvec * D
    A = ocp.A_pattern.copy()
    A.data = Ax
    P = (sp.diags(D) @ ocp.P @ sp.diags(D)).tocsc()
    ref = osqp.OSQP()
    infty = float(osqp.constant("OSQP_INFTY"))
    ref.setup(sp.triu(P, format="csc"), q, A, np.maximum(l, -infty), np.minimum(u, infty), verbose=False,
              eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=500000)
    z_ref = ref.solve().x
    Az = A @ z_ref
    active = np.isclose(Az, u, atol=1e-7) & np.isfinite(u) & (l < u)
    assert active[ocp.lin_rows].any(), "some stage constraint row should be active in this QP"

    hp = HpipmQP(ocp)
    z, ok = hp.solve(Ax, l, u, q)
    assert ok, (hp.last_status, hp.last_iterations)
    f = lambda v: 0.5 * v @ (P @ v) + q @ v  # noqa: E731
    np.testing.assert_allclose(z, z_ref, atol=1e-5)          # scaled units (1 mm, 1 deg, 100 N ...)
    assert abs(f(z) - f(z_ref)) < 1e-6 * max(1.0, abs(f(z_ref)))
    Az = A @ z
    assert np.max(np.maximum(0.0, np.maximum(l - Az, Az - u))) < 1e-7
    # started from the guess (warm_start = 1): the same solution
    warm = HpipmQP(ocp, options={"warm_start": 1})
    z_warm, ok = warm.solve(Ax, l, u, q, guess / D)
    assert ok, (warm.last_status, warm.last_iterations)
    np.testing.assert_allclose(z_warm, z_ref, atol=1e-5)


def test_fatrop_matches_ipopt_on_the_nmpc_nlp(problem):
    """fatrop on the stage form (accelerations as controls, explicit dynamics) converges to
    IPOPT's solution of OCP.nlp, with the pressure-angle limit active."""
    _, ocp, x_hat, qvec, guess = problem
    ip = IpoptSolver(ocp).solve(x_hat, guess, qvec)
    fa = FatropSolver(ocp).solve(x_hat, guess, qvec)
    assert ip.ok and fa.ok
    _, c = ocp.stage_residuals(ip.w)
    assert np.max(c[1:, 7:13]) > -1e-6, "the alpha limit should be active in this problem"
    np.testing.assert_allclose(fa.w[ocp.iq], ip.w[ocp.iq], atol=1e-7)   # m, rad
    np.testing.assert_allclose(fa.w[ocp.iQ], ip.w[ocp.iQ], atol=1e-3)   # N
    viol = ocp.violation(fa.w, x_hat)
    assert viol["dynamics"] < 1e-6 and viol["kinematics"] < 1e-9 and viol["initial"] < 1e-9
