"""hexapod.design: design sweeps over H1..H4 with the Pareto method of the paper's Section 3.

- :mod:`.study`  the study file (TOML) and its validation
- :mod:`.kernel` the compiled evaluation of (N_p, N_c, D_e) for one design
- :mod:`.pareto` Pareto-optimal designs
- :mod:`.sweep`  running a sweep on Dask, journal on disk, resume, final files
"""

from .kernel import Criteria, PoseGrid, evaluate_design
from .pareto import pareto_mask
from .study import Study, load_study, study_from_dict
from .sweep import SweepInterrupted, run_sweep

__all__ = ["Criteria", "PoseGrid", "Study", "SweepInterrupted", "evaluate_design",
           "load_study", "pareto_mask", "run_sweep", "study_from_dict"]
