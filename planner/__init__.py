"""hexapod.planner: offline trajectories validated against every limit.

- :mod:`.trajectory` waypoint files (TOML) and timed-sample files (CSV)
- :mod:`.profile`    sampled profiles; the Cartesian planner (path followed exactly)
- :mod:`.joint`      ruckig jerk-limited actuator profiles, FK back to the platform
- :mod:`.optimal`    minimum-time, singularity-aware OCP (CasADi + IPOPT)
- :mod:`.validate`   every limit at every sample; violations and maxima
- :mod:`.plan`       the planners behind one call, the report, the virtual move
- :mod:`.output`     profile.csv, report.json, profile.png
"""

from .plan import Plan, plan_samples, plan_waypoints, virtual_move
from .profile import Profile
from .trajectory import PLANNERS, TimedSamples, Waypoints, load_timed_samples, load_trajectory, trajectory_from_dict

__all__ = ["PLANNERS", "Plan", "Profile", "TimedSamples", "Waypoints", "load_timed_samples",
           "load_trajectory", "plan_samples", "plan_waypoints", "trajectory_from_dict", "virtual_move"]
