"""Helpers for the real-time HIL with the NMPC: a tabulated reference (it lives with the
scenario's reference in :mod:`hexapod.controller.scenario`; the loop uses it too).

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

from hexapod.controller.scenario import TabulatedReference

__all__ = ["TabulatedReference"]
