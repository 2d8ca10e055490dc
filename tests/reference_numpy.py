"""Plain numpy re-derivation of the 6-PUS model, written from the paper and docs/conventions.md §3-5.

Nothing here imports ``hexapod``: the tests compare the CasADi model against these functions,
so they must not share code with it. Conventions (docs/conventions.md §3-5):

- pose q = (x, y, z, roll, pitch, yaw), R = Rz(yaw) Ry(pitch) Rx(roll), A_i = p + R a_i;
- slider C_i = (x_Bi, y_Bi, theta_i) below its platform joint (Eqs. 1-4);
- row i of E = (e_i, C_i x e_i), e_i = (A_i - C_i) / l_i (Eq. 5);
- pressure angle from column i of E^-1 (Eqs. 18-20);
- twist (dr, dphi) about O moves A_i by dr + dphi x A_i (Eq. 6).

Machine data is passed in as plain arrays: ``a`` (6, 3) platform joints in the platform frame,
``b`` (6, 3) rail feet, ``l`` (6,) link lengths, ``com`` (3,) centre of mass (platform frame).
"""

from __future__ import annotations

import numpy as np

GRAVITY = np.array([0.0, 0.0, -9.81])


# -- geometry ----------------------------------------------------------------------------------
def joint_layout(radius: float, psi: float) -> np.ndarray:
    """Fig. 2a: joint k at 120 deg * (k // 2) -/+ psi / 2 (even / odd k), z = 0."""
    pts = []
    for k in range(6):
        ang = 2.0 * np.pi / 3.0 * (k // 2) + (-psi / 2.0 if k % 2 == 0 else psi / 2.0)
        pts.append([radius * np.cos(ang), radius * np.sin(ang), 0.0])
    return np.array(pts)


def rot_x(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation(angles) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll, pitch, yaw = angles
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def vee(S: np.ndarray) -> np.ndarray:
    """Axial vector of the skew-symmetric part of a 3x3 matrix."""
    K = 0.5 * (S - S.T)
    return np.array([K[2, 1], K[0, 2], K[1, 0]])


# -- kinematics (Eqs. 1-4) -----------------------------------------------------------------------
def platform_points(q, a) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q[:3] + np.asarray(a) @ rotation(q[3:]).T


def ik_from_points(A, b, l):
    """(theta, reach margin l^2 - g^2) for platform joints A (6, 3)."""
    g2 = (A[:, 0] - b[:, 0]) ** 2 + (A[:, 1] - b[:, 1]) ** 2
    margin = np.asarray(l) ** 2 - g2
    with np.errstate(invalid="ignore"):
        theta = A[:, 2] - np.sqrt(margin)
    return theta, margin


def ik(q, a, b, l):
    return ik_from_points(platform_points(q, a), b, l)


def slider_points(theta, b) -> np.ndarray:
    C = np.array(b, dtype=float).copy()
    C[:, 2] = theta
    return C


# -- wrench matrix (Eq. 5) ---------------------------------------------------------------------
def wrench_from_points(A, C, l) -> np.ndarray:
    """Rows (e_i, C_i x e_i), e_i = (A_i - C_i) / l_i (l_i nominal, as given)."""
    e = (A - C) / np.asarray(l)[:, None]
    return np.hstack([e, np.cross(C, e)])


def wrench_matrix(q, a, b, l) -> np.ndarray:
    A = platform_points(q, a)
    theta, _ = ik_from_points(A, b, l)
    return wrench_from_points(A, slider_points(theta, b), l)


def shift_origin(E: np.ndarray, o) -> np.ndarray:
    """Same wrenches, moments about point o: e° -> e° - o x e."""
    E2 = E.copy()
    E2[:, 3:] = E[:, 3:] - np.cross(np.asarray(o, dtype=float), E[:, :3])
    return E2


def det_E(q, a, b, l) -> float:
    return float(np.linalg.det(wrench_matrix(q, a, b, l)))


# -- pressure angles (Eqs. 18-20) ---------------------------------------------------------------
def pressure_angles(q, a, b, l) -> np.ndarray:
    A = platform_points(q, a)
    E = wrench_matrix(q, a, b, l)
    Einv = np.linalg.inv(E)
    alpha = np.empty(6)
    for i in range(6):
        v, w = Einv[:3, i], Einv[3:, i]
        V = v + np.cross(w, A[i])
        e = E[i, :3]
        alpha[i] = np.arccos(min(1.0, abs(V @ e) / np.linalg.norm(V)))
    return alpha


# -- displacement of Eq. 6 and the determinant after it -------------------------------------------
def displaced_det(A, b, l, d, leg_model: str, C_nominal=None) -> float:
    """det(E) after A_i -> A_i + dr + dphi x A_i; sliders re-solved by IK or locked at C_nominal."""
    d = np.asarray(d, dtype=float)
    A2 = A + d[:3] + np.cross(d[3:], A)
    if leg_model == "ik":
        theta, _ = ik_from_points(A2, b, l)
        C = slider_points(theta, b)
    elif leg_model == "locked":
        C = C_nominal
    else:
        raise ValueError(leg_model)
    return float(np.linalg.det(wrench_from_points(A2, C, l)))


def det_gradient_fd(A, b, l, leg_model: str, C_nominal=None, h: float = 1e-6) -> np.ndarray:
    """Central finite differences of det(E) in (dr_x, dr_y, dr_z, dphi_x, dphi_y, dphi_z)."""
    g = np.empty(6)
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        g[k] = (displaced_det(A, b, l, d, leg_model, C_nominal) - displaced_det(A, b, l, -d, leg_model, C_nominal)) / (2 * h)
    return g


# -- dynamics -----------------------------------------------------------------------------------
def centre_of_mass(q, com) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q[:3] + rotation(q[3:]) @ np.asarray(com, dtype=float)


def kinetic_energy_fd(q, dq, a, b, l, com, m, J, m_s, h: float = 1e-5) -> float:
    """T = 1/2 m |v_c|^2 + 1/2 w^T J_base w + 1/2 m_s sum(dtheta^2) on q(t) = q + t dq at t = 0.

    v_c, omega and dtheta by central differences of the trajectory: omega from the skew part
    of R(t + h) R(t - h)^T, which is [omega]_x * 2h to second order.
    """
    q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
    qp, qm = q + h * dq, q - h * dq
    v_c = (centre_of_mass(qp, com) - centre_of_mass(qm, com)) / (2 * h)
    omega = vee(rotation(qp[3:]) @ rotation(qm[3:]).T) / (2 * h)
    R = rotation(q[3:])
    J_base = R @ np.diag(J) @ R.T
    dtheta = (ik(qp, a, b, l)[0] - ik(qm, a, b, l)[0]) / (2 * h)
    return float(0.5 * m * v_c @ v_c + 0.5 * omega @ J_base @ omega + 0.5 * m_s * dtheta @ dtheta)


def potential_energy(q, a, b, l, com, m, m_s, gravity=GRAVITY) -> float:
    gravity = np.asarray(gravity, dtype=float)
    theta, _ = ik(q, a, b, l)
    return float(-m * gravity @ centre_of_mass(q, com) - m_s * gravity[2] * np.sum(theta))


def static_actuator_forces(q, a, b, l, com, m, m_s, gravity=GRAVITY) -> np.ndarray:
    """Actuator forces (along +z on each slider) that hold the machine still at pose q.

    Platform: the link forces f_i e_i (on the line of leg i) balance the weight m g at the
    centre of mass, forces and moments about O: E^T f = -(m g, p_c x m g).
    Slider i: Q_i - f_i e_zi + m_s g_z = 0, i.e. Q_i = f_i e_zi - m_s g_z.
    """
    gravity = np.asarray(gravity, dtype=float)
    E = wrench_matrix(q, a, b, l)
    W = m * gravity
    wrench = np.concatenate([W, np.cross(centre_of_mass(q, com), W)])
    f = np.linalg.solve(E.T, -wrench)
    return f * E[:, 2] - m_s * gravity[2]


def decoupling_matrix(q, a, b, l, com, m, J) -> np.ndarray:
    """D = M^(1/2) E_c^-1 G, E_c about the centre of mass, M = diag(m, m, m, R J R^T)."""
    E = wrench_matrix(q, a, b, l)
    E_c = shift_origin(E, centre_of_mass(q, com))
    R = rotation(np.asarray(q, dtype=float)[3:])
    M_sqrt = np.zeros((6, 6))
    M_sqrt[:3, :3] = np.sqrt(m) * np.eye(3)
    M_sqrt[3:, 3:] = R @ np.diag(np.sqrt(J)) @ R.T
    return M_sqrt @ np.linalg.inv(E_c) @ np.diag(E[:, 2])


def rms_column_cosine(D: np.ndarray) -> float:
    """Root mean square of cos(angle) between the 30 ordered pairs of distinct columns."""
    Dn = D / np.linalg.norm(D, axis=0)
    C = Dn.T @ Dn
    off = C[~np.eye(D.shape[1], dtype=bool)]
    return float(np.sqrt(np.mean(off**2)))


def eq15_matrix(m: float, J) -> np.ndarray:
    """The paper's Eq. 15 wrench matrix of the decoupled mechanism (Fig. 3)."""
    sx, sy, sz = (np.sqrt(Ji / m) for Ji in J)
    return np.array(
        [
            [0, 0, 1, 0, -sy, 0],
            [0, 0, -1, 0, -sy, 0],
            [1, 0, 0, 0, 0, -sz],
            [-1, 0, 0, 0, 0, -sz],
            [0, 1, 0, -sx, 0, 0],
            [0, -1, 0, -sx, 0, 0],
        ],
        dtype=float,
    )


def fd_jacobian(fun, x, h: float = 1e-6) -> np.ndarray:
    """Central finite differences of a vector function (flattened output) at x."""
    x = np.asarray(x, dtype=float)
    cols = []
    for k in range(x.size):
        d = np.zeros_like(x)
        d[k] = h
        cols.append((np.ravel(fun(x + d)) - np.ravel(fun(x - d))) / (2 * h))
    return np.column_stack(cols)


# -- Newton-Euler with rod mass, drive inertia and friction ----------------------------------------
def _path_derivatives(fun, q, dq, ddq, h: float = 1e-3):
    """(f, df/dt, d2f/dt2) at t = 0 of f(q(t)), q(t) = q + t dq + t^2/2 ddq (five-point stencils)."""
    q, dq, ddq = (np.asarray(v, dtype=float) for v in (q, dq, ddq))
    f = {k: np.asarray(fun(q + k * h * dq + 0.5 * (k * h) ** 2 * ddq), dtype=float) for k in (-2, -1, 0, 1, 2)}
    d1 = (f[-2] - 8 * f[-1] + 8 * f[1] - f[2]) / (12 * h)
    d2 = (-f[-2] + 16 * f[-1] - 30 * f[0] + 16 * f[1] - f[2]) / (12 * h * h)
    return f[0], d1, d2


def smooth_friction(dtheta, coulomb, viscous, width) -> np.ndarray:
    return np.asarray(coulomb) * np.tanh(np.asarray(dtheta) / width) + np.asarray(viscous) * np.asarray(dtheta)


def newton_euler_forces(q, dq, ddq, a, b, l, com, m, J, m_s, rod_mass=0.0, reflected=0.0,
                        coulomb=0.0, viscous=0.0, width=1e-3, gravity=GRAVITY, u=None, leg_ik=None) -> np.ndarray:
    """Actuator forces Q (along +z on each slider) for the motion (q, dq, ddq), body by body.

    Rod i (uniform slender rod C_i -> A_i, length L, mass m_r, centre G_i): the platform pushes it
    with -F_i at A_i, its slider with K_i at C_i. Newton: K_i - F_i + m_r g = m_r a_G. Euler about
    G_i, with H_G = m_r L^2/12 e x de/dt exactly (no inertia about the rod's axis):
    (L/2) e x (-F_i - K_i) = m_r L^2/12 e x d2e/dt2. These fix F_i up to its component t_i e_i
    along the rod. Platform: sum F_i + m g = m a_c and sum (A_i - p_c) x F_i = J_b alpha +
    omega x J_b omega, six linear equations in t. Slider i along its rail u_i (default +z):
    (m_s + m_d) d2theta_i = Q_i - K_i . u_i + m_s g . u_i - f_i(dtheta_i), C_i = b_i + theta_i u_i
    (``leg_ik(q)`` gives theta on such rails). Kinematics by finite differences along the path.
    """
    gravity = np.asarray(gravity, dtype=float)
    a, b, l, com = (np.asarray(v, dtype=float) for v in (a, b, l, com))
    A, vA, aA = _path_derivatives(lambda x: platform_points(x, a), q, dq, ddq)
    th, dth, ddth = _path_derivatives(leg_ik or (lambda x: ik(x, a, b, l)[0]), q, dq, ddq)
    u = np.tile([0.0, 0.0, 1.0], (6, 1)) if u is None else np.asarray(u, dtype=float)
    base = b if leg_ik is not None else np.column_stack([b[:, 0], b[:, 1], np.zeros(6)])
    C, vC, aC = base + th[:, None] * u, dth[:, None] * u, ddth[:, None] * u
    pc, _, a_c = _path_derivatives(lambda x: centre_of_mass(x, com), q, dq, ddq)
    R, dR, ddR = _path_derivatives(lambda x: rotation(x[3:]), q, dq, ddq)
    omega = vee(dR @ R.T)
    alpha = vee(ddR @ R.T)  # R'' R^T = [alpha] + [omega]^2, whose skew part is [alpha]
    J_b = R @ np.diag(J) @ R.T
    e = (A - C) / l[:, None]
    dde = (aA - aC) / l[:, None]
    aG = (aA + aC) / 2
    # e x F_i = -(m_r L / 12) e x dde - (m_r / 2) e x (aG - g): F_i = t_i e_i + (e x F_i) x e
    exF = -(rod_mass * l[:, None] / 12) * np.cross(e, dde) - (rod_mass / 2) * np.cross(e, aG - gravity)
    F_perp = np.cross(exF, e)
    lever = A - pc
    M = np.vstack([e.T, np.cross(lever, e).T])  # columns: unit wrench of each t_i about p_c
    rhs = np.concatenate([m * (a_c - gravity) - F_perp.sum(axis=0),
                          J_b @ alpha + np.cross(omega, J_b @ omega) - np.cross(lever, F_perp).sum(axis=0)])
    t = np.linalg.solve(M, rhs)
    F = t[:, None] * e + F_perp
    K = F + rod_mass * (aG - gravity)
    return ((m_s + np.asarray(reflected)) * ddth - m_s * (u @ gravity) + np.einsum("ij,ij->i", K, u)
            + smooth_friction(dth, coulomb, viscous, width))


def rod_kinetic_energy(q, dq, a, b, l, rod_mass) -> float:
    """sum_i m_r/2 * integral_0^1 |v(s)|^2 ds along rod i (v linear in s: two-point Gauss-Legendre, exact)."""
    zero = np.zeros(6)
    _, vA, _ = _path_derivatives(lambda x: platform_points(x, a), q, dq, zero)
    _, dth, _ = _path_derivatives(lambda x: ik(x, a, b, l)[0], q, dq, zero)
    vC = np.column_stack([np.zeros(6), np.zeros(6), dth])
    nodes = 0.5 + np.array([-0.5, 0.5]) / np.sqrt(3.0)
    return float(sum(rod_mass / 2 * 0.5 * np.sum((vC + s * (vA - vC)) ** 2) for s in nodes))
