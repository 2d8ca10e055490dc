"""Lagrangian dynamics (Eqs. 11-13), with gravity and slider masses.

Two independent routes to the same model:

- Actuator space (the paper's Eq. 11): with E_c the wrench matrix about the platform's centre
  of mass and G = diag(e_zi), the twist at the centre of mass is xi_c = E_c^-1 G dtheta/dt, so
  T = 1/2 dtheta^T M_theta dtheta + ..., M_theta = G^T E_c^-T M E_c^-1 G + m_s I,
  M = diag(m, m, m, J_base). Lagrange (Eq. 12): d/dt(dT/d dtheta) - dT/dtheta + dV/dtheta = Q.
- Pose space (what the controller integrates): T = 1/2 m |v_c|^2 + 1/2 omega^T J_base omega
  + 1/2 m_s |J_theta dq|^2 with v_c, omega from the pose rates, and
  M_q(q) ddq + h(q, dq) = J_theta(q)^T Q, J_theta = d theta / d q.

V = -m g . p_c - m_s g_z sum(theta_i): platform and sliders in gravity.

Optional physics of :class:`~hexapod.models.machine.MassProperties`, each zero by default and
then absent from the expressions (the functions are the same, bit for bit, as without them):

- rods of mass m_r, each a uniform slender rod from C_i to A_i: T_i = m_r/6 (|v_A|^2 + v_A.v_C
  + |v_C|^2) (the integral of 1/2 |v|^2 dm along the rod, exact: a slender rod has no inertia
  about its own axis), V_i = -m_r g . (A_i + C_i)/2;
- reflected drive mass m_d,i per actuator: 1/2 m_d,i dtheta_i^2 (no weight);
- rail friction per actuator, f_i = c_i tanh(dtheta_i / w) + b_i dtheta_i, a force the actuator
  must overcome: Q = (frictionless Q) + f(dtheta). The tanh keeps the model smooth for the
  optimizers; w (``coulomb_width``) is the speed at which it reaches tanh(1) = 76 % of c_i.

Every derivative is taken by CasADi's automatic differentiation.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .geometry import Geometry
from .kinematics import angular_velocity_map, leg_heights, platform_points, rotation_matrix, slider_points, transmission
from .machine import MassProperties
from .screws import det_and_adjugate, shift_moment_origin, wrench_rows


def _theta(q: ca.SX, geometry: Geometry) -> ca.SX:
    theta, _ = leg_heights(platform_points(q, geometry), geometry)
    return ca.vertcat(*theta)


def centre_of_mass(q: ca.SX, geometry: Geometry) -> ca.SX:
    """p_c = p + R c (base frame)."""
    return q[0:3] + ca.mtimes(rotation_matrix(q[3:6]), ca.DM(geometry.com))


def inertia_base(q: ca.SX, mass: MassProperties) -> ca.SX:
    """J_base = R diag(J) R^T."""
    R = rotation_matrix(q[3:6])
    return ca.mtimes(ca.mtimes(R, ca.diag(ca.DM(mass.J))), R.T)


def friction(dtheta: ca.SX, mass: MassProperties) -> ca.SX | None:
    """f(dtheta) = c tanh(dtheta / w) + b dtheta per actuator, or None without friction."""
    if not mass.has_friction:
        return None
    c, b = ca.DM(mass.coulomb), ca.DM(mass.viscous)
    return c * ca.tanh(dtheta / mass.coulomb_width) + b * dtheta


def _rail_gravity(geometry: Geometry, mass: MassProperties) -> ca.DM:
    """g . u_i per rail (g_z on vertical rails)."""
    return ca.DM(np.asarray(geometry.u) @ np.asarray(mass.gravity, dtype=float))


def _rod_points(q: ca.SX, geometry: Geometry) -> tuple[list[ca.SX], list[ca.SX]]:
    A = platform_points(q, geometry)
    theta, _ = leg_heights(A, geometry)
    return A, slider_points(theta, geometry)


def potential_energy(q: ca.SX, geometry: Geometry, mass: MassProperties) -> ca.SX:
    g = ca.DM(mass.gravity)
    if geometry.vertical_rails:
        V = -mass.m * ca.dot(g, centre_of_mass(q, geometry)) - mass.m_s * g[2] * ca.sum1(_theta(q, geometry))
    else:  # slider i at b_i + theta_i u_i: its height along g changes by (g . u_i) theta_i
        V = -mass.m * ca.dot(g, centre_of_mass(q, geometry)) - mass.m_s * ca.dot(_rail_gravity(geometry, mass), _theta(q, geometry))
    if mass.rod_mass:
        A, C = _rod_points(q, geometry)
        V = V - mass.rod_mass * sum(ca.dot(g, (A[i] + C[i]) / 2) for i in range(len(A)))
    return V


def kinetic_energy_pose(q: ca.SX, dq: ca.SX, geometry: Geometry, mass: MassProperties) -> ca.SX:
    """T from the pose rates: 1/2 m |v_c|^2 + 1/2 omega^T J_base omega + 1/2 m_s |dtheta|^2."""
    v_c = ca.jtimes(centre_of_mass(q, geometry), q, dq)
    omega = ca.mtimes(angular_velocity_map(q[3:6]), dq[3:6])
    dtheta = ca.jtimes(_theta(q, geometry), q, dq)
    T = (
        0.5 * mass.m * ca.dot(v_c, v_c)
        + 0.5 * ca.dot(omega, ca.mtimes(inertia_base(q, mass), omega))
        + 0.5 * mass.m_s * ca.dot(dtheta, dtheta)
    )
    if any(mass.reflected_mass):
        T = T + 0.5 * ca.dot(ca.DM(mass.reflected_mass), dtheta * dtheta)
    if mass.rod_mass:
        A, C = _rod_points(q, geometry)
        for i in range(len(A)):
            v_A, v_C = ca.jtimes(A[i], q, dq), ca.jtimes(C[i], q, dq)
            T = T + mass.rod_mass / 6 * (ca.dot(v_A, v_A) + ca.dot(v_A, v_C) + ca.dot(v_C, v_C))
    return T


def actuator_mass_matrix(q: ca.SX, geometry: Geometry, mass: MassProperties) -> ca.SX:
    """M_theta(q) = G^T E_c^-T M E_c^-1 G + m_s I (Eq. 11 in matrix form)."""
    A = platform_points(q, geometry)
    theta, _ = leg_heights(A, geometry)
    rows = wrench_rows(A, slider_points(theta, geometry), geometry.l)
    rows_c = shift_moment_origin(rows, centre_of_mass(q, geometry))
    det, adj = det_and_adjugate(rows_c)
    E_inv = ca.vertcat(*[ca.horzcat(*r) for r in adj]) / det
    G = ca.diag(ca.vertcat(*transmission(rows, geometry)))
    M = ca.diagcat(mass.m * ca.SX.eye(3), inertia_base(q, mass))
    X = ca.mtimes(E_inv, G)
    M_theta = ca.mtimes(ca.mtimes(X.T, M), X) + mass.m_s * ca.SX.eye(6)
    if any(mass.reflected_mass):
        M_theta = M_theta + ca.diag(ca.DM(mass.reflected_mass))
    if mass.rod_mass:
        # v_A = v_c + omega x (A - p_c) = [I, -[A - p_c]x] X dtheta; v_C = u_i dtheta_i
        p_c = centre_of_mass(q, geometry)
        for i in range(len(A)):
            r = A[i] - p_c
            skew = ca.vertcat(ca.horzcat(0, -r[2], r[1]), ca.horzcat(r[2], 0, -r[0]), ca.horzcat(-r[1], r[0], 0))
            P = ca.mtimes(ca.horzcat(ca.SX.eye(3), -skew), X)
            S = ca.SX.zeros(3, 6)
            S[2, i] = 1
            PS = ca.mtimes(P.T, S)
            M_theta = M_theta + mass.rod_mass / 3 * (ca.mtimes(P.T, P) + 0.5 * (PS + PS.T) + ca.mtimes(S.T, S))
    return M_theta


def kinetic_energy_actuator(q: ca.SX, dtheta: ca.SX, geometry: Geometry, mass: MassProperties) -> ca.SX:
    """T of Eq. 11 from the actuator rates at pose q."""
    return 0.5 * ca.dot(dtheta, ca.mtimes(actuator_mass_matrix(q, geometry, mass), dtheta))


def has_extra_physics(mass: MassProperties) -> bool:
    """Rod mass, reflected drive mass or friction given (all zero: the plain model's expressions)."""
    return bool(mass.rod_mass or any(mass.reflected_mass) or mass.has_friction)


def pose_dynamics(q: ca.SX, dq: ca.SX, geometry: Geometry, mass: MassProperties):
    """(M_q, h, J_theta) with M_q ddq + h = J_theta^T Q.

    The plain model takes M_q and h from the Hessian of T; with rods, drive mass or friction
    they come from :func:`pose_residual` (linear in ddq: M_q = dr/d ddq, h = r at ddq = 0,
    Q = 0), the same equations at a third of the expression size.
    """
    if has_extra_physics(mass):
        ddq = ca.SX.sym("ddq_", 6)
        r = pose_residual(q, dq, ddq, ca.SX.zeros(6), geometry, mass)
        J_theta = ca.jacobian(_theta(q, geometry), q)
        return ca.jacobian(r, ddq), ca.substitute(r, ddq, ca.SX.zeros(6)), J_theta
    T = kinetic_energy_pose(q, dq, geometry, mass)
    V = potential_energy(q, geometry, mass)
    M_q = ca.hessian(T, dq)[0]
    p = ca.mtimes(M_q, dq)
    h = ca.mtimes(ca.jacobian(p, q), dq) - ca.gradient(T, q) + ca.gradient(V, q)
    J_theta = ca.jacobian(_theta(q, geometry), q)
    f = friction(ca.mtimes(J_theta, dq), mass)
    if f is not None:
        h = h + ca.mtimes(J_theta.T, f)
    return M_q, h, J_theta


def pose_residual(q: ca.SX, dq: ca.SX, ddq: ca.SX, Q: ca.SX, geometry: Geometry, mass: MassProperties) -> ca.SX:
    """r = M_q(q) ddq + h(q, dq) - J_theta(q)^T Q, from the bodies' accelerations (no Hessians).

    The same Lagrange equations as :func:`pose_dynamics`, evaluated the cheap way: for a body
    whose point c(q) has velocity J_c dq, d/dt dT/d dq - dT/dq = J_c^T m (J_c ddq + dJ_c/dt dq);
    for the platform's rotation (omega = W dq_rot, inertia J_base in base axes) it is
    W^T (J_base domega/dt + omega x J_base omega); gravity enters as -J^T m g. The rates
    dJ/dt dq are forward-mode directional derivatives. The Jacobian of r is about a third the
    size of that of the Hessian form, which is what makes the NMPC's linearisation fast;
    tests check both forms give the same r.
    """
    g = ca.DM(mass.gravity)
    c = centre_of_mass(q, geometry)
    theta = _theta(q, geometry)
    J_c = ca.jacobian(c, q)
    J_t = ca.jacobian(theta, q)
    acc_c = ca.mtimes(J_c, ddq) + ca.jtimes(ca.mtimes(J_c, dq), q, dq)
    acc_t = ca.mtimes(J_t, ddq) + ca.jtimes(ca.mtimes(J_t, dq), q, dq)
    W = angular_velocity_map(q[3:6])
    omega = ca.mtimes(W, dq[3:6])
    domega = ca.mtimes(W, ddq[3:6]) + ca.jtimes(omega, q, dq)
    I = inertia_base(q, mass)
    rot = ca.mtimes(W.T, ca.mtimes(I, domega) + ca.cross(omega, ca.mtimes(I, omega)))
    slider = mass.m_s * (acc_t - (g[2] if geometry.vertical_rails else _rail_gravity(geometry, mass))) - Q
    if any(mass.reflected_mass):
        slider = slider + ca.DM(mass.reflected_mass) * acc_t
    f = friction(ca.mtimes(J_t, dq), mass)
    if f is not None:
        slider = slider + f
    r = (
        mass.m * ca.mtimes(J_c.T, acc_c - g)
        + ca.vertcat(ca.SX.zeros(3), rot)
        + ca.mtimes(J_t.T, slider)
    )
    if mass.rod_mass:
        # T = m/6 (|v_A|^2 + v_A.v_C + |v_C|^2): the Lagrange terms are J_A^T m (a_A/3 + a_C/6)
        # + J_C^T m (a_C/3 + a_A/6); the weight acts at the midpoint
        A, C = _rod_points(q, geometry)
        m_r = mass.rod_mass
        for i in range(len(A)):
            J_A, J_C = ca.jacobian(A[i], q), ca.jacobian(C[i], q)
            a_A = ca.mtimes(J_A, ddq) + ca.jtimes(ca.mtimes(J_A, dq), q, dq)
            a_C = ca.mtimes(J_C, ddq) + ca.jtimes(ca.mtimes(J_C, dq), q, dq)
            r = r + m_r * (ca.mtimes(J_A.T, a_A / 3 + a_C / 6 - g / 2) + ca.mtimes(J_C.T, a_C / 3 + a_A / 6 - g / 2))
    return r


def actuator_inverse_dynamics(
    q: ca.SX, dtheta: ca.SX, ddtheta: ca.SX, geometry: Geometry, mass: MassProperties
) -> ca.SX:
    """Q from Eq. 12 in actuator space: M_theta ddtheta + dM_theta/dt dtheta - dT/dtheta + dV/dtheta."""
    M_th = actuator_mass_matrix(q, geometry, mass)
    J_theta = ca.jacobian(_theta(q, geometry), q)
    dq = ca.solve(J_theta, dtheta)  # pose rates that produce dtheta
    w = ca.SX.sym("w", 6)  # dtheta held fixed while differentiating with respect to q
    p_w = ca.mtimes(M_th, w)
    T_w = 0.5 * ca.dot(w, p_w)
    V = potential_energy(q, geometry, mass)
    dM_dtheta = ca.substitute(ca.jtimes(p_w, q, dq), w, dtheta)
    dT_dq = ca.substitute(ca.gradient(T_w, q), w, dtheta)
    dT_dtheta = ca.solve(J_theta.T, dT_dq)
    dV_dtheta = ca.solve(J_theta.T, ca.gradient(V, q))
    Q = ca.mtimes(M_th, ddtheta) + dM_dtheta - dT_dtheta + dV_dtheta
    f = friction(dtheta, mass)
    return Q if f is None else Q + f
