"""hexapod.models: the symbolic CasADi model of the 6-PUS manipulator.

Where each equation of the paper lives:

- Eqs. 1-4 (inverse kinematics), A_i(q), rotation convention: :mod:`.kinematics`
- Forward kinematics, assembly modes (damped Newton):          :mod:`.fk`
- Identification of the per-leg geometry (calibration):       :mod:`.calibration`
- Eq. 5 (wrench matrix E, det(E), G, e_z):                     :mod:`.screws`
- Eqs. 6-10 (gradient of det(E), twists inside singularity):   :mod:`.singularity`
- Eqs. 11-13 (kinetic energy, Lagrange equations):             :mod:`.dynamics`
- Eqs. 14-16 (dynamical decoupling, coupling index):           :mod:`.decoupling`
- Eqs. 17-21 (pressure angles):                                :mod:`.pressure`
- Design H1..H4, joint layout (Fig. 2):                        :mod:`.geometry`
- Machine file (TOML), limits, mass properties:                :mod:`.machine`
- casadi.Function objects and numpy batches:                   :mod:`.model`
- Compiled path (code generation, on-disk cache):              :mod:`.codegen`
"""

from .exceptions import (
    CompilerUnavailable,
    ForwardKinematicsError,
    HexapodError,
    InputError,
    PoseInputError,
)
from .geometry import N_LEGS, Design, Geometry, joint_layout
from .machine import Limits, Machine, MassProperties, load_machine, machine_from_dict, machine_path, reference_machine_path
from .model import ANGLE_NAMES, POSE_NAMES, FKResult, Model, NumericFunction, SymbolicModel, decoupling_from_wrenches

__all__ = [
    "ANGLE_NAMES",
    "CompilerUnavailable",
    "Design",
    "FKResult",
    "ForwardKinematicsError",
    "Geometry",
    "HexapodError",
    "InputError",
    "Limits",
    "Machine",
    "MassProperties",
    "Model",
    "N_LEGS",
    "NumericFunction",
    "POSE_NAMES",
    "PoseInputError",
    "SymbolicModel",
    "decoupling_from_wrenches",
    "joint_layout",
    "load_machine",
    "machine_from_dict",
    "machine_path",
    "reference_machine_path",
]
