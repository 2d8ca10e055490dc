"""The compiled path: same numbers as CasADi's virtual machine, an on-disk cache reused
across processes, and a fallback with one warning when no compiler is found."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

from hexapod.models import Model, load_machine
from hexapod.models import codegen as codegen_module

CHEAP = ["ik", "wrench", "pressure", "analysis", "jacobian_theta", "det_gradient_ik", "det_gradient_locked",
         "decoupling", "mass_matrix_pose", "gravity_compensation", "platform_points"]


def _box_poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.array([-0.05, -0.05, 0.36, *np.radians([-8, -8, -8])])
    hi = np.array([0.05, 0.05, 0.44, *np.radians([8, 8, 8])])
    return lo + (hi - lo) * rng.random((n, 6))


@pytest.fixture(scope="module")
def models():
    m = load_machine()
    return Model(m, backend="compiled"), Model(m, backend="vm")


@pytest.mark.parametrize("name", CHEAP)
def test_compiled_equals_vm(models, name):
    compiled, vm = models
    Q = _box_poses(300, seed=1)
    a = compiled.numeric(name)(Q)
    b = vm.numeric(name)(Q)
    assert compiled.numeric(name).backend == "compiled" and vm.numeric(name).backend == "vm"
    for key in a:
        scale = max(1.0, float(np.max(np.abs(b[key]))))
        assert np.max(np.abs(a[key] - b[key])) <= 1e-12 * scale, key


def test_compiled_equals_vm_for_two_input_dynamics(models):
    compiled, vm = models
    rng = np.random.default_rng(2)
    Q = _box_poses(50, seed=3)
    dq = rng.normal(size=(50, 6)) * 0.1
    tau = rng.normal(size=(50, 6)) * 50
    a = compiled.num.forward_dynamics(Q, dq, tau)["ddq"]
    b = vm.num.forward_dynamics(Q, dq, tau)["ddq"]
    assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b)))


_CHILD = """
import json, sys
import numpy as np
from hexapod.models import Model, load_machine
m = Model(load_machine(), backend="compiled")
f = m.numeric("analysis")
r = f(np.array([0.01, -0.02, 0.41, 0.05, -0.03, 0.02]))
print(json.dumps({"compiled_now": f._compiled.compiled_now, "path": str(f._compiled.path),
                  "det": float(r["det_E"])}))
"""


def test_cache_is_reused_across_processes(tmp_path):
    env = dict(os.environ, HEXAPOD_CACHE_DIR=str(tmp_path / "cache"))
    runs = [json.loads(subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True,
                                      text=True, check=True).stdout) for _ in range(2)]
    assert runs[0]["compiled_now"] is True
    assert runs[1]["compiled_now"] is False
    assert runs[0]["path"] == runs[1]["path"]
    assert runs[0]["det"] == runs[1]["det"]
    leftovers = [p.name for p in (tmp_path / "cache").iterdir() if p.name.startswith(".build")]
    assert leftovers == []


def test_no_compiler_falls_back_with_one_warning(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv("HEXAPOD_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(codegen_module, "_warned_no_compiler", False)
    m = Model(load_machine(), backend="auto")
    Q = _box_poses(20, seed=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = m.num.analysis(Q)
        m.num.wrench(Q)
        m.num.ik(Q)
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1 and "virtual machine" in messages[0]
    assert m.numeric("analysis").backend == "vm"
    b = Model(load_machine(), backend="vm").num.analysis(Q)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_compiled_backend_demanded_without_compiler_raises(monkeypatch, tmp_path):
    from hexapod.models import CompilerUnavailable

    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    with pytest.raises(CompilerUnavailable, match="no C compiler"):
        Model(load_machine(), backend="compiled").num.ik(np.array([0, 0, 0.4, 0, 0, 0.0]))
