"""hexapod-mpc: planning and model-predictive control for 6-PUS parallel manipulators.

Sub-packages (one per role, docs/conventions.md §1):

- :mod:`hexapod.models`     the symbolic CasADi model (kinematics, screws, dynamics)
- :mod:`hexapod.design`     design sweeps (Section 3 of the paper)
- :mod:`hexapod.planner`    offline trajectory generation
- :mod:`hexapod.controller` NMPC and state estimation
- :mod:`hexapod.hil`        CAN drive interface and hardware-in-the-loop
- :mod:`hexapod.cli`        the ``hexapod`` command
"""

__version__ = "0.1.0"
