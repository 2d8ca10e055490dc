"""Screws: the wrench matrix E (Eq. 5), det(E), G and the e_z margins.

Row i of E holds the Pluecker coordinates of the unit wrench along leg i,
``(e_i, e°_i)`` with ``e_i = (A_i - C_i) / l_i`` and ``e°_i = C_i x e_i``, the moment about
the origin O (the same as A_i x e_i, both points lie on the line). With the twist
xi = (v_O, omega) of the platform, E xi = G dtheta/dt, G = diag(e_zi).

det(E) is computed by Laplace expansion with memoised minors (64 distinct sub-determinants
instead of 720 products), which also gives the adjugate: adj(E) = det(E) E^-1 with no
division, so quantities built on it (the pressure angles) stay finite at det(E) = 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from .geometry import N_LEGS


def wrench_rows(A: Sequence[ca.SX], C: Sequence[ca.SX], l: Sequence[float]) -> list[list[ca.SX]]:
    """Rows (e_x, e_y, e_z, e°_x, e°_y, e°_z) of E as nested lists of SX scalars."""
    rows = []
    for i in range(N_LEGS):
        e = (A[i] - C[i]) / l[i]
        m = ca.cross(C[i], e)
        rows.append([e[0], e[1], e[2], m[0], m[1], m[2]])
    return rows


def shift_moment_origin(rows: list[list[ca.SX]], origin: ca.SX) -> list[list[ca.SX]]:
    """The same wrenches with moments about ``origin``: e° -> e° - origin x e."""
    out = []
    for r in rows:
        e = ca.vertcat(*r[:3])
        m = ca.vertcat(*r[3:]) - ca.cross(origin, e)
        out.append(r[:3] + [m[0], m[1], m[2]])
    return out


def as_matrix(rows: list[list[ca.SX]]) -> ca.SX:
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


class _Minors:
    """Memoised minors of a square matrix given as nested lists of SX scalars."""

    def __init__(self, m: list[list[ca.SX]]):
        self.m = m
        self.memo: dict[tuple[tuple[int, ...], tuple[int, ...]], ca.SX] = {}

    def __call__(self, rows: tuple[int, ...], cols: tuple[int, ...]) -> ca.SX:
        if len(rows) == 1:
            return self.m[rows[0]][cols[0]]
        key = (rows, cols)
        hit = self.memo.get(key)
        if hit is not None:
            return hit
        r0, rest = rows[0], rows[1:]
        total = 0
        for k, c in enumerate(cols):
            term = self.m[r0][c] * self(rest, cols[:k] + cols[k + 1 :])
            total = total + term if k % 2 == 0 else total - term
        self.memo[key] = total
        return total


def det_and_adjugate(rows: list[list[ca.SX]]) -> tuple[ca.SX, list[list[ca.SX]]]:
    """det(E) and adj(E) (adj[j][i] = cofactor (i, j)) of a 6x6 matrix of SX scalars."""
    n = len(rows)
    minors = _Minors(rows)
    all_idx = tuple(range(n))
    adj = [[ca.SX(0)] * n for _ in range(n)]
    for i in range(n):
        r = all_idx[:i] + all_idx[i + 1 :]
        for j in range(n):
            sign = 1 if (i + j) % 2 == 0 else -1
            adj[j][i] = sign * minors(r, all_idx[:j] + all_idx[j + 1 :])
    det = minors(all_idx, all_idx)
    return det, adj


def determinant(rows: list[list[ca.SX]]) -> ca.SX:
    """det of a square matrix of SX scalars by memoised Laplace expansion."""
    n = len(rows)
    idx = tuple(range(n))
    return _Minors(rows)(idx, idx)
