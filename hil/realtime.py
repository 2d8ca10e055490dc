"""Helpers for the real-time HIL with the NMPC: a tabulated reference.

``ControlLoop.references(t)`` evaluates the scenario's reference at the N + 1 NMPC stages from t
in one vectorised call every NMPC step; on the development machine that call costs ~0.1-0.2 ms,
on the one drive cycle out of ten that also takes the NMPC's plan. :class:`TabulatedReference`
gives the same values from a table on the drive-cycle grid, filled a second at a time (one
vectorised evaluation per 1000 grid points, as ``ControlLoop.reference_at`` does for the log):

>>> scenario = dataclasses.replace(scenario, reference=TabulatedReference(scenario.reference, machine.drive_cycle))
>>> loop = ControlLoop(model, scenario, theta0=theta0, nmpc=AsyncNMPC(scenario, mode="realtime"))

Times off the grid (or negative) are evaluated directly. The table is filled ahead of time:
:meth:`TabulatedReference.prefill` fills [0, T] before a run.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["TabulatedReference"]

_CHUNK = 1000


class TabulatedReference:
    """``reference(t) -> (q, dq)`` of a scenario's :class:`~hexapod.controller.scenario.Reference`,
    tabulated on the grid k * step (module docstring)."""

    def __init__(self, reference: Any, step: float, chunk: int = _CHUNK):
        if not step > 0:
            raise ValueError(f"step = {step!r}: expected > 0")
        self.reference = reference
        self.step = float(step)
        self.chunk = int(chunk)
        self._q: dict[int, np.ndarray] = {}
        self._dq: dict[int, np.ndarray] = {}
        self.direct = 0
        """Calls answered by evaluating the reference itself (off the grid or before t = 0)."""

    def __getattr__(self, name: str) -> Any:  # kind, centre, ... of the wrapped reference
        return getattr(self.__dict__["reference"], name)

    def _fill(self, c: int) -> None:
        ts = (c * self.chunk + np.arange(self.chunk)) * self.step
        q, dq = self.reference(ts)
        self._q[c], self._dq[c] = np.asarray(q), np.asarray(dq)

    def prefill(self, duration: float) -> None:
        """Tabulate [0, duration] (plus one chunk) now rather than during the run."""
        for c in range(int(duration / self.step) // self.chunk + 2):
            if c not in self._q:
                self._fill(c)

    def __call__(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        scalar = np.ndim(t) == 0
        t_arr = np.atleast_1d(np.asarray(t, dtype=float))
        n = t_arr.size
        if n > 1:
            # fast path: evenly spaced grid times within one chunk (the NMPC's stages) -> a slice
            step = self.step
            t0 = float(t_arr[0])
            k0, stride = round(t0 / step), round((float(t_arr[1]) - t0) / step)
            c0, i0 = divmod(k0, self.chunk)
            i1 = i0 + stride * (n - 1)
            if (k0 >= 0 and stride > 0 and i1 < self.chunk
                    and np.abs(t_arr - (k0 + stride * np.arange(n)) * step).max() <= 1e-9 * step):
                if c0 not in self._q:
                    self._fill(c0)
                return self._q[c0][i0:i1 + 1:stride].copy(), self._dq[c0][i0:i1 + 1:stride].copy()
        k = np.rint(t_arr / self.step)
        if t_arr.size == 0 or np.any(k < 0) or np.any(np.abs(k * self.step - t_arr) > 1e-9 * self.step):
            self.direct += 1
            return self.reference(t)
        k = k.astype(np.int64)
        c, i = np.divmod(k, self.chunk)
        c0, c1 = int(c[0]), int(c[-1])
        for cc in range(min(c0, c1), max(c0, c1) + 1):
            if cc not in self._q:
                self._fill(cc)
        if c0 == c1:
            q, dq = self._q[c0][i], self._dq[c0][i]
        else:
            q = np.stack([self._q[int(a)][b] for a, b in zip(c, i)])
            dq = np.stack([self._dq[int(a)][b] for a, b in zip(c, i)])
        if scalar:
            return q[0], dq[0]
        return q, dq
