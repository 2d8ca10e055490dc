"""The simulated machine (controller/sim/plant.py) and its settings.

Independent references: scipy's solve_ivp on the model's forward dynamics, energy T + V of the
model, and plain numpy for the disturbance: the generalized force of a wrench from a
finite-difference Jacobian of the centre of mass p_c = p + R c and the angular-velocity map W
from finite differences of R (omega^ = dR/da R^T), with R and c rebuilt in
``tests/reference_numpy.py``; ddq = M_q^-1 (J_c^T F + W^T M) solved in numpy.

Only the reference machine's plant is compiled (one C compilation per session); plants of
other machines run on the CasADi virtual machine.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from tests import reference_numpy as rn

from hexapod.controller.sim import Plant, PlantError
from hexapod.controller.settings import PlantSettings
from hexapod.models import InputError, Model, machine_from_dict

G = 9.81


@pytest.fixture(scope="module")
def q_tilted(machine):
    return machine.home + np.array([0.012, -0.008, 0.01, 0.05, -0.04, 0.07])


def _acceleration(plant: Plant, Q: np.ndarray, dt: float = 1e-7) -> np.ndarray:
    """ddq at the plant's state from one tiny step at rest: dq(dt) / dt = ddq + O(dt)."""
    dq0 = plant.dq
    plant.step(Q, dt)
    return (plant.dq - dq0) / dt


def _centre_of_mass_np(q, com):
    return q[:3] + rn.rotation(q[3:]) @ com


def _generalized_wrench_np(q, com, F, M, h=1e-6):
    """J_c^T F + [0; W^T M] with J_c and W by central finite differences (numpy only)."""
    J_c = rn.fd_jacobian(lambda v: _centre_of_mass_np(v, com), q, h)
    W = np.zeros((3, 3))
    R = rn.rotation(q[3:])
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        dR = (rn.rotation(q[3:] + e) - rn.rotation(q[3:] - e)) / (2 * h)
        W[:, j] = rn.vee(dR @ R.T)
    return J_c.T @ F + np.r_[np.zeros(3), W.T @ M]


# -- the plain dynamics ------------------------------------------------------------------------
def test_gravity_compensation_holds_home(machine, model_vm):
    plant = Plant(machine)
    Q = model_vm.num.gravity_compensation(machine.home)["Q"]
    for _ in range(round(0.5 / machine.drive_cycle)):
        status = plant.step(Q)
    assert status.t == pytest.approx(0.5, abs=1e-12)
    assert np.max(np.abs(plant.q - machine.home)) < 1e-10
    assert np.max(np.abs(plant.dq)) < 1e-9
    assert not status.any_saturated
    np.testing.assert_allclose(plant.theta, model_vm.num.ik(plant.q)["theta"], atol=1e-15)


def test_free_motion_conserves_energy(machine, model_vm):
    plant = Plant(machine, q0=machine.home + np.r_[0.005, -0.004, 0.0, 0.02, -0.01, 0.03],
                  dq0=np.r_[0.05, -0.03, 0.02, 0.3, -0.2, 0.4])
    E = []
    for _ in range(100):  # 0.1 s at 1 kHz, no actuator force: it falls and spins
        q, dq = plant.q, plant.dq
        E.append(float(model_vm.num.kinetic_energy_pose(q, dq)["T"] + model_vm.num.potential_energy(q)["V"]))
        plant.step(np.zeros(6))
    E.append(float(model_vm.num.kinetic_energy_pose(plant.q, plant.dq)["T"] + model_vm.num.potential_energy(plant.q)["V"]))
    V0, V1 = (float(model_vm.num.potential_energy(q)["V"]) for q in (machine.home, plant.q))
    assert V0 - V1 > 0.3  # J: it really fell
    # RK4: the drift over 100 steps (2e-14 J measured) stays far below 1e-11 J
    assert np.max(np.abs(np.array(E) - E[0])) < 1e-11


def test_rk4_matches_solve_ivp(machine, model_vm, q_tilted):
    dq0 = np.r_[0.03, -0.02, 0.04, 0.2, -0.1, 0.15]
    Q = model_vm.num.gravity_compensation(q_tilted)["Q"] + np.r_[10.0, -5.0, 3.0, 0.0, 8.0, -2.0]
    plant = Plant(machine, q0=q_tilted, dq0=dq0)
    for _ in range(round(0.05 / machine.drive_cycle)):
        plant.step(Q)

    def rhs(_t, x):
        return np.r_[x[6:], model_vm.num.forward_dynamics(x[:6], x[6:], Q)["ddq"]]

    sol = solve_ivp(rhs, (0.0, 0.05), np.r_[q_tilted, dq0], method="DOP853", rtol=1e-10, atol=1e-13)
    x_ref = sol.y[:, -1]
    assert sol.success
    moved = np.max(np.abs(x_ref[:6] - q_tilted))
    assert moved > 1e-3
    # RK4's global error goes with h^4: 3e-12 and 9e-11 at a 1 ms step
    scale = (machine.drive_cycle / 1e-3) ** 4
    np.testing.assert_allclose(plant.x[:6], x_ref[:6], rtol=0, atol=2e-11 * scale)
    np.testing.assert_allclose(plant.x[6:], x_ref[6:], rtol=0, atol=5e-10 * scale)


def test_long_step_is_split_into_drive_cycles(machine, model_vm, q_tilted):
    Q = model_vm.num.gravity_compensation(q_tilted)["Q"] + 5.0
    a, b = Plant(machine, q0=q_tilted), Plant(machine, q0=q_tilted)
    a.step(Q, 4 * machine.drive_cycle)
    for _ in range(4):
        b.step(Q)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-14)
    assert a.t == pytest.approx(b.t, abs=1e-15)


def test_compiled_and_virtual_machine_plants_agree(machine, model_vm, q_tilted):
    Q = model_vm.num.gravity_compensation(q_tilted)["Q"] + np.r_[4.0, -2.0, 0.0, 1.0, 3.0, -1.0]
    s = PlantSettings(disturbance_force=(1.0, -2.0, 3.0), disturbance_moment=(0.1, 0.0, -0.2))
    a, b = Plant(machine, s, q0=q_tilted), Plant(machine, s, q0=q_tilted, backend="vm")
    assert (a._step_fn.backend, b._step_fn.backend) == ("compiled", "vm")
    for _ in range(20):
        a.step(Q)
        b.step(Q)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-14)
    np.testing.assert_allclose(a.theta, b.theta, rtol=0, atol=1e-15)


def test_without_a_compiler_the_plant_runs_on_the_virtual_machine(machine, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.warns(RuntimeWarning, match="virtual machine"):
        plant = Plant(machine)
    assert plant._step_fn.backend == "vm"
    plant.step(np.zeros(6))
    assert plant.t == pytest.approx(machine.drive_cycle)


# -- saturation --------------------------------------------------------------------------------
def test_saturation_clips_exactly_at_the_limit(machine, q_tilted):
    lim = machine.limits.force
    Q = np.array([500.0, -1000.0, 399.9, -lim, lim + 1e-9, 0.0])
    clipped = np.array([lim, -lim, 399.9, -lim, lim, 0.0])
    a, b = Plant(machine, q0=q_tilted), Plant(machine, q0=q_tilted)
    status = a.step(Q)
    b.step(clipped)
    np.testing.assert_array_equal(status.Q_applied, clipped)
    np.testing.assert_array_equal(status.saturated, [True, True, False, False, True, False])
    np.testing.assert_array_equal(a.x, b.x)
    assert status.any_saturated and a.saturation_steps == 1 and b.saturation_steps == 0


# -- disturbance wrench ------------------------------------------------------------------------
def test_disturbance_wrench_acceleration_vs_numpy(machine_dict_factory):
    """Offset centre of mass and a tilted pose, so that J_c and W are not trivial."""
    com = np.array([0.01, -0.02, 0.03])
    machine = machine_from_dict(machine_dict_factory(com=com))
    model = Model(machine, backend="vm")
    q = machine.home + np.array([0.01, 0.02, -0.01, 0.08, -0.06, 0.1])
    F, M = np.array([3.0, -4.0, machine.mass.m * G]), np.array([0.5, -0.3, 0.8])
    plant = Plant(machine, disturbance=lambda t: (F, M), q0=q, backend="vm")
    ddq = _acceleration(plant, model.num.gravity_compensation(q)["Q"])
    expected = np.linalg.solve(model.num.mass_matrix_pose(q)["M_q"], _generalized_wrench_np(q, com, F, M))
    np.testing.assert_allclose(ddq, expected, rtol=1e-5, atol=1e-6)
    assert expected[2] > 1.0  # the platform's weight upward: it accelerates up


def test_step_disturbance_starts_on_time(machine, model_vm):
    F_up = machine.mass.m * G
    s = PlantSettings(disturbance_start=0.010, disturbance_duration=0.020, disturbance_force=(0.0, 0.0, F_up))
    plant = Plant(machine, s)
    Q = model_vm.num.gravity_compensation(machine.home)["Q"]
    dt = machine.drive_cycle
    i0, i1 = round(0.010 / dt), round(0.030 / dt)  # the steps that end at 10 ms and at 30 ms
    vz = []
    for _ in range(round(0.040 / dt)):
        plant.step(Q)
        vz.append(plant.dq[2])
    vz = np.array(vz)
    assert np.max(np.abs(vz[:i0])) < 1e-12  # before t0 = 10 ms: at rest
    a_z = (vz[i1 - 1] - vz[i0 - 1]) / 0.020  # while it acts: about F / (m + effective slider mass)
    M = model_vm.num.mass_matrix_pose(machine.home)["M_q"]
    assert a_z == pytest.approx(np.linalg.solve(M, np.r_[0, 0, F_up, 0, 0, 0])[2], rel=0.02)
    assert np.ptp(vz[i1:]) < 1e-3 * abs(vz[i1])  # after it stops: coasting (nearly constant speed)


# -- model mismatch ----------------------------------------------------------------------------
def test_mismatch_needs_exactly_the_extra_weight(machine, model_vm):
    s = PlantSettings(mass_scale=1.2)
    plant = Plant(machine, s, backend="vm")
    assert plant.machine.mass.m == pytest.approx(1.2 * machine.mass.m)
    assert machine.mass.m == 5.0  # the nominal machine is untouched
    home = machine.home
    Q_nom = model_vm.num.gravity_compensation(home)["Q"]
    extra = np.r_[0.0, 0.0, 0.2 * machine.mass.m * G, 0.0, 0.0, 0.0]  # the missing weight (com at P)
    # the mismatched machine's compensation differs by J_theta^-T (extra weight), nothing else
    Q_plant = Model(plant.machine, backend="vm").num.gravity_compensation(home)["Q"]
    J = model_vm.num.jacobian_theta(home)["J_theta"]
    np.testing.assert_allclose(Q_plant - Q_nom, np.linalg.solve(J.T, extra), rtol=1e-10, atol=1e-10)
    # under the nominal compensation it sinks with ddq = -M_plant^-1 (extra weight)
    M_plant = Model(plant.machine, backend="vm").num.mass_matrix_pose(home)["M_q"]
    ddq = _acceleration(plant, Q_nom)
    np.testing.assert_allclose(ddq, -np.linalg.solve(M_plant, extra), rtol=1e-5, atol=1e-7)
    assert ddq[2] < -0.5
    # and the extra weight carried by a disturbance force holds it
    held = Plant(machine, PlantSettings(mass_scale=1.2, disturbance_force=(0.0, 0.0, extra[2])), backend="vm")
    for _ in range(100):
        held.step(Q_nom)
    assert np.max(np.abs(held.q - home)) < 1e-10


# -- encoders ----------------------------------------------------------------------------------
def test_measurement_is_a_whole_number_of_counts(machine, q_tilted):
    res = 1e-7
    plant = Plant(machine, PlantSettings(encoder_resolution=res, encoder_noise=1e-6),
                  rng=np.random.default_rng(7), q0=q_tilted)
    readings = np.array([plant.measure() for _ in range(2000)])
    counts = plant.counts(readings)
    np.testing.assert_array_equal(counts * res, readings)
    assert np.max(np.abs(readings / res - np.rint(readings / res))) < 1e-6
    noise = readings - plant.theta
    assert np.std(noise) == pytest.approx(1e-6, rel=0.05)
    assert abs(np.mean(noise)) < 1e-7
    again = Plant(machine, PlantSettings(encoder_resolution=res, encoder_noise=1e-6),
                  rng=np.random.default_rng(7), q0=q_tilted)
    np.testing.assert_array_equal(again.measure(), readings[0])  # seeded: reproducible


def test_noise_free_reading_rounds_to_the_nearest_count(machine, q_tilted):
    res = 1e-7
    plant = Plant(machine, q0=q_tilted)
    theta = plant.measure()
    assert np.max(np.abs(theta - plant.theta)) <= res / 2 + 1e-18
    np.testing.assert_array_equal(theta, np.round(plant.theta / res) * res)
    exact = Plant(machine, PlantSettings(encoder_resolution=0.0), q0=q_tilted)
    np.testing.assert_array_equal(exact.measure(), exact.theta)


def test_force_ripple_is_seeded_and_unsaturated(machine, model_vm):
    Q = model_vm.num.gravity_compensation(machine.home)["Q"]
    runs = []
    for _ in range(2):
        plant = Plant(machine, PlantSettings(force_noise=2.0), rng=np.random.default_rng(3))
        for _ in range(20):
            status = plant.step(Q)
        runs.append(plant.x)
        np.testing.assert_array_equal(status.Q_applied, Q)  # the status reports the command
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.max(np.abs(runs[0][:6] - machine.home)) > 1e-8  # it did push the platform


# -- failures ----------------------------------------------------------------------------------
def test_leaving_the_workspace_raises_and_keeps_the_last_state(machine):
    plant = Plant(machine, dq0=np.r_[3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(PlantError, match=r"leg \d.*reach margin"):
        for _ in range(200):
            plant.step(np.zeros(6))
    assert np.isfinite(plant.x).all() and plant.t < 0.2


def test_bad_input_is_rejected(machine):
    plant = Plant(machine)
    with pytest.raises(InputError, match=r"Q\[2\] = nan: actuator force not finite"):
        plant.step(np.array([0, 0, math.nan, 0, 0, 0]))
    with pytest.raises(InputError, match=r"Q: expected 6 actuator forces"):
        plant.step(np.zeros(5))
    with pytest.raises(InputError, match=r"dt = 0"):
        plant.step(np.zeros(6), 0)
    with pytest.raises(InputError, match=r"plant.encoder_noise = 1e-06: a noisy plant needs a seeded generator"):
        Plant(machine, PlantSettings(encoder_noise=1e-6))
    with pytest.raises(InputError, match=r"leg \d cannot reach"):
        Plant(machine, q0=machine.home + np.r_[0.4, 0, 0, 0, 0, 0])
    assert plant.t == 0.0 and np.array_equal(plant.q, machine.home)


# -- settings ----------------------------------------------------------------------------------
def test_plant_settings_from_dict():
    s = PlantSettings.from_dict(
        {"encoder_resolution": "0.5 um", "encoder_noise": 1e-6, "mass_scale": 1.2,
         "disturbance_start": "20 ms", "disturbance_force": [0, 0, "0.1 kN"], "disturbance_moment": [0, 0.5, 0]},
        where="plant",
    )
    assert s.encoder_resolution == pytest.approx(5e-7)
    assert s.disturbance_start == pytest.approx(0.02)
    assert s.disturbance_force == (0.0, 0.0, 100.0)
    assert s.has_disturbance and s.disturbance_at(0.019) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert s.disturbance_at(0.02) == ((0.0, 0.0, 100.0), (0.0, 0.5, 0.0))
    assert PlantSettings.from_dict({}) == PlantSettings()


@pytest.mark.parametrize(
    "table, message",
    [
        ({"encoder_noise": -1}, r"^plant.encoder_noise = -1: expected >= 0 m$"),
        ({"encoder_nois": 1}, r"^plant.encoder_nois = 1: unknown key; expected one of encoder_resolution, "),
        ({"mass_scale": 0}, r"^plant.mass_scale = 0: expected > 0$"),
        ({"mass_scale": True}, r"^plant.mass_scale = True: expected a number"),
        ({"encoder_resolution": "1 kg"}, r"^plant.encoder_resolution = '1 kg': unknown length unit 'kg'; expected m, cm, mm or um$"),
        ({"disturbance_force": [0, 0]}, r"^plant.disturbance_force = \[0, 0\]: expected a list of 3 numbers in N$"),
        ({"disturbance_moment": [0, "x", 0]}, r"^plant.disturbance_moment\[1\] = 'x': expected a number, optionally with a moment unit$"),
        ({"integration_step": -0.001}, r"^plant.integration_step = -0.001: expected > 0 s$"),
    ],
)
def test_plant_settings_reject_bad_values(table, message):
    with pytest.raises(InputError, match=message):
        PlantSettings.from_dict(table, where="plant")


def test_plant_settings_checked_in_python_too():
    with pytest.raises(InputError, match=r"^plant.force_noise = -2.0: expected >= 0 N$"):
        PlantSettings(force_noise=-2.0)
    with pytest.raises(InputError, match=r"^plant.disturbance_force = \(1.0, 2.0\): expected 3 numbers in N$"):
        PlantSettings(disturbance_force=(1.0, 2.0))
    assert PlantSettings(disturbance_force=[1, 2, 3]).disturbance_force == (1.0, 2.0, 3.0)
