"""hexapod.controller: the closed loop's building blocks (the NMPC itself is an open issue).

- :mod:`.settings`  frozen settings dataclasses for the plant and the estimator, from TOML dicts
- :mod:`.plant`     the simulated machine: RK4 of the pose-space Lagrangian dynamics at the
                    drive cycle, force saturation, mismatch, disturbance wrench, encoders
- :mod:`.estimator` EKF on (q, dq) with theta = IK(q), Mahalanobis gating of the encoders
- :mod:`.drive`     ruckig online setpoints at the drive cycle and the CSP servo of each drive
"""

from .drive import DriveServo, ServoGains, Setpoint, SetpointGenerator
from .estimator import PREDICTION_NOT_FINITE, REJECT_GATED, REJECT_NOT_FINITE, Estimator, EstimatorStatus
from .plant import Plant, PlantError, PlantStatus
from .settings import EstimatorSettings, PlantSettings

__all__ = ["DriveServo", "ServoGains", "Setpoint", "SetpointGenerator", "PREDICTION_NOT_FINITE", "REJECT_GATED", "REJECT_NOT_FINITE", "Estimator", "EstimatorSettings",
           "EstimatorStatus", "Plant", "PlantError", "PlantSettings", "PlantStatus"]
