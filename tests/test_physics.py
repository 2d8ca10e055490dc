"""Rod mass, reflected drive mass and rail friction (machine file [dynamics] rod_mass, [drive]
reflected_mass, [friction]) against an independent Newton-Euler derivation in numpy.

``reference_numpy.newton_euler_forces`` treats each rod as a body (Newton and Euler about its
centre, a slender rod's angular momentum), the platform and the sliders as bodies, and takes
every velocity and acceleration by finite differences along the path: no Lagrangian, no CasADi.
Energies: the rods' kinetic energy by quadrature along each rod.
"""

from __future__ import annotations

import numpy as np
import pytest
from tests import reference_numpy as rn
from tests.conftest import REF, reference_box_poses

from hexapod.models import InputError, Model, machine_from_dict

ROD = 0.3
REFLECTED = np.array([1.5, 1.2, 1.0, 0.8, 1.1, 1.3])
COULOMB = np.array([10.0, 12.0, 8.0, 9.0, 11.0, 13.0])
VISCOUS = np.array([40.0, 35.0, 30.0, 45.0, 50.0, 25.0])
WIDTH = 0.01


@pytest.fixture(scope="module")
def physics_model(machine_dict_factory):
    data = machine_dict_factory(name="physics")
    data["dynamics"]["rod_mass"] = ROD
    data["drive"]["reflected_mass"] = REFLECTED.tolist()
    data["friction"] = {"coulomb": COULOMB.tolist(), "viscous": VISCOUS.tolist(), "width": WIDTH}
    return Model(machine_from_dict(data), backend="vm")


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(99)
    qs = reference_box_poses(rng, 4)
    dqs = rng.normal(size=(4, 6)) * np.r_[0.1, 0.1, 0.1, 0.5, 0.5, 0.5]
    ddqs = rng.normal(size=(4, 6)) * np.r_[1.0, 1.0, 1.0, 5.0, 5.0, 5.0]
    return qs, dqs, ddqs


def _ne(q, dq, ddq, **physics):
    return rn.newton_euler_forces(q, dq, ddq, REF.a, REF.b, REF.l, REF.com, REF.m, REF.J, REF.m_s, **physics)


PHYSICS = {"rod_mass": ROD, "reflected": REFLECTED, "coulomb": COULOMB, "viscous": VISCOUS, "width": WIDTH}


def test_newton_euler_reference_reproduces_the_plain_model(model_vm, states):
    """The numpy Newton-Euler with no rod mass, drive or friction gives the model's forces: the
    reference itself is checked on the machine the rest of the suite checks."""
    for q, dq, ddq in zip(*states):
        np.testing.assert_allclose(model_vm.num.inverse_dynamics_pose(q, dq, ddq)["Q"], _ne(q, dq, ddq),
                                   rtol=1e-7, atol=1e-7)


def test_inverse_dynamics_with_rods_drives_and_friction_vs_newton_euler(physics_model, model_vm, states):
    for q, dq, ddq in zip(*states):
        expected = _ne(q, dq, ddq, **PHYSICS)
        Q_pose = physics_model.num.inverse_dynamics_pose(q, dq, ddq)["Q"]
        np.testing.assert_allclose(Q_pose, expected, rtol=1e-7, atol=1e-7)
        _, dth, ddth = rn._path_derivatives(lambda x: rn.ik(x, REF.a, REF.b, REF.l)[0], q, dq, ddq)
        Q_act = physics_model.num.inverse_dynamics_actuator(q, dth, ddth)["Q"]
        np.testing.assert_allclose(Q_act, expected, rtol=1e-7, atol=1e-7)
        # the pose residual (the NMPC's form) vanishes at these forces
        r = physics_model.num.pose_residual(q, dq, ddq, expected)["r"]
        assert np.max(np.abs(r)) < 1e-6
        # the extra physics is not negligible (so the comparison tests it)
        assert np.max(np.abs(expected - model_vm.num.inverse_dynamics_pose(q, dq, ddq)["Q"])) > 1.0
    # each piece alone against Newton-Euler (rods only, friction only)
    q, dq, ddq = (s[0] for s in states)
    for key, extra in (("rod_mass", {"rod_mass": ROD}), ("friction", {"coulomb": COULOMB, "viscous": VISCOUS, "width": WIDTH})):
        data = {"rod_mass": 0.0, "reflected_mass": (0.0,) * 6, "coulomb": (0.0,) * 6, "viscous": (0.0,) * 6}
        if key == "rod_mass":
            data["rod_mass"] = ROD
        else:
            data.update(coulomb=tuple(COULOMB), viscous=tuple(VISCOUS), coulomb_width=WIDTH)
        import dataclasses

        machine = physics_model.machine
        single = Model(dataclasses.replace(machine, mass=dataclasses.replace(machine.mass, **data)), backend="vm")
        np.testing.assert_allclose(single.num.inverse_dynamics_pose(q, dq, ddq)["Q"], _ne(q, dq, ddq, **extra),
                                   rtol=1e-7, atol=1e-7)


def test_kinetic_and_potential_energy_with_rods_and_drives(physics_model, states):
    for q, dq, _ in zip(*states):
        T_plain = rn.kinetic_energy_fd(q, dq, REF.a, REF.b, REF.l, REF.com, REF.m, REF.J, REF.m_s)
        dth = rn._path_derivatives(lambda x: rn.ik(x, REF.a, REF.b, REF.l)[0], q, dq, np.zeros(6))[1]
        T = T_plain + rn.rod_kinetic_energy(q, dq, REF.a, REF.b, REF.l, ROD) + 0.5 * REFLECTED @ dth**2
        assert physics_model.num.kinetic_energy_pose(q, dq)["T"] == pytest.approx(T, rel=1e-8)
        assert physics_model.num.kinetic_energy_actuator(q, dth)["T"] == pytest.approx(T, rel=1e-8)
        A = rn.platform_points(q, REF.a)
        th = rn.ik(q, REF.a, REF.b, REF.l)[0]
        mid_z = (A[:, 2] + th) / 2
        V = rn.potential_energy(q, REF.a, REF.b, REF.l, REF.com, REF.m, REF.m_s) + ROD * 9.81 * mid_z.sum()
        assert physics_model.num.potential_energy(q)["V"] == pytest.approx(V, rel=1e-12)


def test_forward_dynamics_power_balance_with_friction(physics_model, states):
    """d(T + V)/dt = Q . dtheta - f(dtheta) . dtheta along the forward-dynamics motion, with T and V
    from numpy (platform by finite differences, rods by quadrature, drives, rod weights)."""
    def energy(q, dq):
        dth = rn._path_derivatives(lambda x: rn.ik(x, REF.a, REF.b, REF.l)[0], q, dq, np.zeros(6))[1]
        A = rn.platform_points(q, REF.a)
        th = rn.ik(q, REF.a, REF.b, REF.l)[0]
        return (rn.kinetic_energy_fd(q, dq, REF.a, REF.b, REF.l, REF.com, REF.m, REF.J, REF.m_s)
                + rn.rod_kinetic_energy(q, dq, REF.a, REF.b, REF.l, ROD) + 0.5 * REFLECTED @ dth**2
                + rn.potential_energy(q, REF.a, REF.b, REF.l, REF.com, REF.m, REF.m_s)
                + ROD * 9.81 * ((A[:, 2] + th) / 2).sum())

    Q = np.array([60.0, -20.0, 35.0, 80.0, 10.0, 45.0])
    for q, dq, _ in zip(*states):
        ddq = physics_model.num.forward_dynamics(q, dq, Q)["ddq"]
        h = 1e-4
        E_p = energy(q + h * dq + 0.5 * h * h * ddq, dq + h * ddq)
        E_m = energy(q - h * dq + 0.5 * h * h * ddq, dq - h * ddq)
        dth = rn._path_derivatives(lambda x: rn.ik(x, REF.a, REF.b, REF.l)[0], q, dq, ddq)[1]
        power = Q @ dth - rn.smooth_friction(dth, COULOMB, VISCOUS, WIDTH) @ dth
        assert (E_p - E_m) / (2 * h) == pytest.approx(power, rel=1e-5, abs=1e-5)


def test_gravity_compensation_with_rods_vs_statics(physics_model, machine):
    """At rest friction and drive inertia vanish; the rods' weight is Newton-Euler's static part."""
    q = np.array([0.02, -0.01, 0.41, 0.05, -0.03, 0.08])
    zero = np.zeros(6)
    np.testing.assert_allclose(physics_model.num.gravity_compensation(q)["Q"], _ne(q, zero, zero, **PHYSICS),
                               rtol=1e-8, atol=1e-8)


def test_machine_file_keys_checked(machine_dict_factory):
    data = machine_dict_factory()
    data["friction"] = {"coulomb": [1.0] * 5}
    with pytest.raises(InputError, match="friction.coulomb"):
        machine_from_dict(data)
    data["friction"] = {"viscous": [1.0, 1.0, -1.0, 1.0, 1.0, 1.0]}
    with pytest.raises(InputError, match=r"friction.viscous\[2\]"):
        machine_from_dict(data)
    data = machine_dict_factory()
    data["dynamics"]["rod_mass"] = -0.1
    with pytest.raises(InputError, match="dynamics.rod_mass"):
        machine_from_dict(data)
    data = machine_dict_factory()
    data["drive"]["reflected_mass"] = "2 kg"
    with pytest.raises(InputError, match="drive.reflected_mass"):
        machine_from_dict(data)


def test_defaults_leave_the_functions_unchanged(machine_dict_factory, machine):
    """Zero physics written out in the file builds the same CasADi functions as no keys at all."""
    data = machine_dict_factory(name=machine.name)
    data["dynamics"]["rod_mass"] = 0.0
    data["drive"]["reflected_mass"] = [0.0] * 6
    data["friction"] = {"coulomb": [0.0] * 6, "viscous": [0.0] * 6}
    explicit = Model(machine_from_dict(data), backend="vm")
    plain = Model(machine, backend="vm")
    for name in ("forward_dynamics", "pose_residual", "mass_matrix_actuator", "potential_energy"):
        assert getattr(explicit.sym, name).serialize() == getattr(plain.sym, name).serialize()
