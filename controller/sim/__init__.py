"""hexapod.controller.sim: the simulated machine that both links drive.

- :mod:`.plant`  :class:`Plant`: RK4 of the pose-space Lagrangian dynamics at the drive cycle,
                 force saturation, mismatch, disturbance wrench, encoders
- :mod:`.servo`  :class:`DriveServo`: the CSP position servo of the six drives
"""

from .plant import Plant, PlantError, PlantStatus
from .servo import DriveServo, ServoGains

__all__ = ["DriveServo", "Plant", "PlantError", "PlantStatus", "ServoGains"]
