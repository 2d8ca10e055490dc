"""hexapod.controller: the NMPC and the closed loop around it (docs/conventions.md §7).

- :mod:`.settings`  frozen settings dataclasses for the plant and the estimator, from TOML dicts
- :mod:`.sim`       the simulated machine: plant, drive servo, encoders (package)
- :mod:`.estimator` EKF on (q, dq) with theta = IK(q), Mahalanobis gating of the encoders
- :mod:`.setpoints` ruckig online setpoints at the drive cycle
- :mod:`.ocp`       the NMPC's optimal control problem (multiple shooting, soft constraints)
- :mod:`.mpc`       NMPC: real-time iteration with OSQP, IPOPT to convergence, fallbacks
- :mod:`.async_nmpc` the NMPC in a worker process (for real-time loops)
- :mod:`.scenario`  scenario files: reference motion, plant, estimator and NMPC settings
- :mod:`.loop`      ControlLoop: estimator + NMPC + ruckig, one step per drive cycle
- :mod:`.runtime`   the one closed loop: link, clock, supervisor, recorder (simulation and HIL)
- :mod:`.report`    the summary, the log CSV, the plots and the writer of a run's files
- :mod:`.simulate`  closed-loop simulation without CAN and its outputs
"""

from .estimator import Estimator
from .loop import ControlLoop
from .settings import EstimatorSettings, PlantSettings
from .setpoints import SetpointGenerator

__all__ = ["ControlLoop", "Estimator", "EstimatorSettings", "PlantSettings", "SetpointGenerator"]
