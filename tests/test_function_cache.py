"""The on-disk cache of built CasADi functions (``models.codegen.cached_function``).

A cached function must compute exactly what a fresh build computes; every parameter it is built
from must change its key; a damaged file must be rebuilt, an unwritable folder must only cost
the caching.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from tests import reference_numpy as rn

from hexapod.controller.estimator import measurement_function
from hexapod.models import Geometry, Model
from hexapod.models.codegen import FastFunction, cached_function, fingerprint, function_key


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HEXAPOD_CACHE_DIR", str(tmp_path))
    return tmp_path


def _counting(build):
    calls = []

    def wrapped():
        calls.append(1)
        return build()

    return wrapped, calls


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.zeros((n, 6))
    q[:, 0:2] = rng.uniform(-0.04, 0.04, (n, 2))
    q[:, 2] = rng.uniform(0.37, 0.43, n)
    q[:, 3:] = np.radians(rng.uniform(-6, 6, (n, 3)))
    return q


def test_second_call_loads_what_the_first_built(cache, machine, ref):
    model = Model(machine, backend="vm")
    build, calls = _counting(lambda: measurement_function(model))
    f1, k1 = cached_function("ekf_meas", build, machine)
    f2, k2 = cached_function("ekf_meas", build, machine)
    assert len(calls) == 1 and k1 == k2
    assert (cache / f"ekf_meas-{k1}.casadi").exists()
    for q in _poses(20, 1):
        th1, J1 = (np.asarray(v) for v in f1(q))
        th2, J2 = (np.asarray(v) for v in f2(q))
        assert np.array_equal(th1, th2) and np.array_equal(J1, J2)
        # and both are the inverse kinematics of the numpy re-derivation
        np.testing.assert_allclose(th2.ravel(), rn.ik(q, ref.a, ref.b, ref.l)[0], atol=1e-12)


def test_a_changed_parameter_is_a_new_key_and_a_new_build(cache, machine, ref):
    g = machine.geometry
    other = machine.with_geometry(Geometry(a=g.a, b=g.b, l=g.l + 0.01, com=g.com))
    build_a, calls_a = _counting(lambda: measurement_function(Model(machine, backend="vm")))
    build_b, calls_b = _counting(lambda: measurement_function(Model(other, backend="vm")))
    fa, ka = cached_function("ekf_meas", build_a, machine)
    fb, kb = cached_function("ekf_meas", build_b, other)
    assert ka != kb and calls_a == [1] and calls_b == [1]
    q = _poses(1, 2)[0]
    ta, tb = np.asarray(fa(q)[0]).ravel(), np.asarray(fb(q)[0]).ravel()
    np.testing.assert_allclose(ta, rn.ik(q, ref.a, ref.b, ref.l)[0], atol=1e-12)
    np.testing.assert_allclose(tb, rn.ik(q, ref.a, ref.b, ref.l + 0.01)[0], atol=1e-12)
    assert np.max(np.abs(ta - tb)) > 1e-3  # longer links: the sliders sit lower


def test_fingerprint_is_exact_and_refuses_what_it_cannot_key(machine):
    assert fingerprint(0.1) != fingerprint(np.nextafter(0.1, 1.0))
    assert fingerprint(np.array([1.0, 2.0])) != fingerprint(np.array([1.0, 2.0], dtype=np.float32))
    home = machine.home.copy()
    home[2] += 1e-15
    assert function_key("f", machine) != function_key("f", dataclasses.replace(machine, home=home))
    assert function_key("f", machine) != function_key("g", machine)
    with pytest.raises(TypeError, match="cannot key"):
        fingerprint(object())


def test_a_damaged_file_is_rebuilt_and_replaced(cache, machine):
    x = ca.SX.sym("x", 2)
    build, calls = _counting(lambda: ca.Function("twice", [x], [2 * x]))
    _, key = cached_function("twice", build, machine)
    path = cache / f"twice-{key}.casadi"
    path.write_text(path.read_text()[:40])  # truncated
    f, _ = cached_function("twice", build, machine)
    assert calls == [1, 1]
    assert np.array_equal(np.asarray(f([1.5, -2.0])).ravel(), [3.0, -4.0])
    g, _ = cached_function("twice", build, machine)  # the replaced file is read back
    assert calls == [1, 1] and np.array_equal(np.asarray(g([1.0, 1.0])).ravel(), [2.0, 2.0])


def test_an_unwritable_cache_only_costs_the_caching(tmp_path, monkeypatch, machine):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("HEXAPOD_CACHE_DIR", str(blocker / "cache"))  # a folder under a file
    x = ca.SX.sym("x")
    build, calls = _counting(lambda: ca.Function("square", [x], [x * x]))
    f, _ = cached_function("square", build, machine)
    cached_function("square", build, machine)
    assert calls == [1, 1] and float(f(3.0)) == 9.0


def test_cached_fast_function_compiled_equals_vm(cache, machine):
    model = Model(machine, backend="vm")
    fc = FastFunction.cached("ekf_meas", lambda: measurement_function(model), (machine,), backend="compiled")
    fv = FastFunction.cached("ekf_meas", lambda: measurement_function(model), (machine,), backend="vm")
    assert fc.backend == "compiled" and fv.backend == "vm"
    for q in _poses(10, 3):
        fc.inputs[0][:] = q
        fv.inputs[0][:] = q
        (tc, Jc), (tv, Jv) = [o.copy() for o in fc()], [o.copy() for o in fv()]
        np.testing.assert_allclose(tc, tv, rtol=0, atol=1e-13)
        np.testing.assert_allclose(Jc, Jv, rtol=0, atol=1e-12)
    # the shared object is keyed by the function's key: one library for the two instances
    assert len(list(cache.glob("ekf_meas-*.so"))) == 1


def test_the_index_names_the_library_and_a_missing_library_is_rebuilt(cache, machine, monkeypatch):
    from hexapod.models import codegen

    model = Model(machine, backend="vm")
    f, key = cached_function("ekf_meas", lambda: measurement_function(model), machine)
    first = FastFunction(f, key=key, backend="compiled")
    generated = []
    real = codegen.generate_source
    monkeypatch.setattr(codegen, "generate_source", lambda g: generated.append(1) or real(g))
    again = FastFunction(f, key=key, backend="compiled")  # index and library present: no C generated
    assert generated == [] and again.backend == "compiled"
    (so,) = cache.glob("ekf_meas-*.so")
    so.unlink()
    rebuilt = FastFunction(f, key=key, backend="compiled")  # the index names a missing library
    assert generated == [1] and so.exists()
    q = _poses(1, 4)[0]
    for ff in (first, rebuilt):
        ff.inputs[0][:] = q
    np.testing.assert_array_equal(first()[1], rebuilt()[1])


def test_a_cached_ocp_builds_no_expression_and_evaluates_the_same(cache, machine, monkeypatch):
    from hexapod.controller import ocp as ocp_module
    from hexapod.controller.settings import MPCSettings

    model = Model(machine)
    settings = MPCSettings(horizon=4)
    built = ocp_module.OCP(model, settings)

    def no_build(*args, **kwargs):
        raise AssertionError("the stage expressions were built again")

    with monkeypatch.context() as mp:
        mp.setattr(ocp_module, "_stage_expressions", no_build)
        loaded = ocp_module.OCP(model, settings)
    for name in ("_Jr_rows", "_Jr_cols", "_Jc_rows", "_Jc_cols"):
        np.testing.assert_array_equal(getattr(built, name), getattr(loaded, name))
    rng = np.random.default_rng(5)
    Z = np.tile(np.r_[machine.home, np.zeros(12), np.full(6, 20.0)], (settings.horizon + 1, 1))
    Z += rng.normal(0.0, 1e-3, Z.shape)
    outs = []
    for ocp in (built, loaded):
        ocp._eval.inputs[0][:] = Z.ravel()  # stage k's z at [k * NZ, (k + 1) * NZ)
        outs.append([o.copy() for o in ocp._eval()])
        r, c = ocp.stage_values(Z[1])
        outs[-1] += [np.asarray(r), np.asarray(c)]
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)
    # another alpha limit is another function: the pressure-angle rows move
    other = ocp_module.OCP(model, MPCSettings(horizon=4, alpha_backoff=settings.alpha_backoff + 0.05))
    _, c_other = other.stage_values(Z[1])
    _, c_built = built.stage_values(Z[1])
    assert not np.allclose(np.asarray(c_other), np.asarray(c_built))
