"""hexapod.controller: the NMPC and the closed loop around it (DESIGN.md sections 4-5).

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

from .setpoints import Setpoint, SetpointGenerator
from .estimator import PREDICTION_NOT_FINITE, REJECT_GATED, REJECT_NOT_FINITE, Estimator, EstimatorStatus
from .settings import EstimatorSettings, PlantSettings

__all__ = ["Setpoint", "SetpointGenerator", "PREDICTION_NOT_FINITE", "REJECT_GATED", "REJECT_NOT_FINITE", "Estimator", "EstimatorSettings",
           "EstimatorStatus", "PlantSettings"]

from .loop import LOG_COLUMNS, Command, ControlLoop  # noqa: E402
from .mpc import NMPC, MPCStep  # noqa: E402
from .ocp import OCP  # noqa: E402
from .scenario import Scenario, load_scenario  # noqa: E402
from .settings import MPCSettings  # noqa: E402
from .simulate import simulate, write_outputs  # noqa: E402

__all__ += ["LOG_COLUMNS", "Command", "ControlLoop", "NMPC", "MPCStep", "OCP", "Scenario", "load_scenario",
            "MPCSettings", "simulate", "write_outputs"]
