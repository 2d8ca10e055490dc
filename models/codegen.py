"""The compiled path: CasADi code generation, compiled by the system C compiler.

A ``casadi.Function`` is turned into C with ``casadi.CodeGenerator``; a small batch driver is
appended that evaluates the function on N inputs stored pose after pose (numpy's row-major
layout), so a batch call is one foreign call with no copies. The shared object is cached on
disk under a key made of the generated source, the compiler and its flags, so a second process
(or a later run) loads it without compiling. Files are written under a temporary name and
renamed, so concurrent processes never see half a library.

Building the symbolic functions themselves (the EKF's step, the plant's RK4 step) takes most of
a loop's set-up, a large part of it spent on the same machine each time. :func:`cached_function`
keeps the serialized ``casadi.Function`` on disk under a key made of its name, what it was built
from (the machine's parameters, settings), the CasADi version and the source text of the
modules that build functions (``models/`` and ``controller/``): any change of code or
parameters is a new key. Under that key a small index file names the shared object, which
stays keyed by its source: a second run loads both without building or generating anything,
and a code edit that does not change the generated C does not recompile.

Cache folder: ``$HEXAPOD_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/hexapod-mpc``, else
``~/.cache/hexapod-mpc``. Compiler: ``$CC`` if set, else ``cc`` or ``gcc`` on the PATH. With no
working compiler, :func:`compile_function` raises
:class:`~hexapod.models.exceptions.CompilerUnavailable` and :mod:`hexapod.models.model` falls
back to CasADi's virtual machine with one warning per process.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import warnings
from collections.abc import Callable
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from .exceptions import CompilerUnavailable
from .fileio import atomic_write, atomic_write_text

DEFAULT_FLAGS = ("-O2", "-fPIC", "-shared")

_BATCH_DRIVER = """
#include <stdlib.h>
/* hexapod-mpc grid driver: evaluate {name} at n_outer * n_inner points. Input k of point
   (o, i) starts at ins[k] + o * s_outer[k] + i * s_inner[k] (a stride 0 broadcasts it);
   output k of point (o, i) is written at outs[k] + (o * n_inner + i) * nnz_out[k]. */
CASADI_SYMBOL_EXPORT int {name}_grid(long long n_outer, long long n_inner, const casadi_real** ins,
                                     const long long* s_outer, const long long* s_inner, casadi_real** outs) {{
  static const long long nnz_out[] = {{{nnz_out}}};
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  {name}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real** arg = (const casadi_real**) malloc(sizeof(casadi_real*) * (sz_arg + 1));
  casadi_real** res = (casadi_real**) malloc(sizeof(casadi_real*) * (sz_res + 1));
  casadi_int* iw = (casadi_int*) malloc(sizeof(casadi_int) * (sz_iw + 1));
  casadi_real* w = (casadi_real*) malloc(sizeof(casadi_real) * (sz_w + 1));
  int flag = 0;
  if (!arg || !res || !iw || !w) flag = -1;
  for (long long o = 0; o < n_outer && flag == 0; ++o) {{
    for (long long i = 0; i < n_inner && flag == 0; ++i) {{
      long long p = o * n_inner + i;
      for (int k = 0; k < {n_in}; ++k) arg[k] = ins[k] + o * s_outer[k] + i * s_inner[k];
      for (int k = 0; k < {n_out}; ++k) res[k] = outs[k] + p * nnz_out[k];
      flag = {name}(arg, res, iw, w, 0);
    }}
  }}
  free(arg); free(res); free(iw); free(w);
  return flag;
}}
"""


def cache_dir() -> Path:
    """The on-disk cache of compiled functions (read from the environment at call time)."""
    explicit = os.environ.get("HEXAPOD_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hexapod-mpc"


def find_compiler() -> str:
    """Path of the C compiler, or raise CompilerUnavailable."""
    requested = os.environ.get("CC")
    candidates = [requested] if requested else ["cc", "gcc", "clang"]
    for name in candidates:
        path = shutil.which(name)
        if path:
            return path
    raise CompilerUnavailable(f"no C compiler found (tried {', '.join(candidates)})")


def generate_source(f: ca.Function) -> str:
    """C source of ``f`` plus the grid driver ``<name>_grid``."""
    cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False, "casadi_int": "long long int"})
    cg.add(f)
    driver = _BATCH_DRIVER.format(
        name=f.name(),
        n_in=f.n_in(),
        n_out=f.n_out(),
        nnz_out=", ".join(str(f.nnz_out(k)) for k in range(f.n_out())) or "0",
    )
    return cg.dump() + driver


_warned_no_compiler = False


def warn_no_compiler(err: Exception) -> None:
    """One RuntimeWarning per process when a function falls back to CasADi's virtual machine."""
    global _warned_no_compiler
    if not _warned_no_compiler:
        warnings.warn(
            f"hexapod-mpc: {err}; falling back to the CasADi virtual machine (slower, same numbers)",
            RuntimeWarning,
            stacklevel=3,
        )
        _warned_no_compiler = True


def fingerprint(obj: object) -> str:
    """Exact, canonical text of what a function is built from: dataclasses field by field, arrays
    by dtype, shape and bytes, floats by ``float.hex``; raises TypeError for anything else."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = ",".join(f"{f.name}={fingerprint(getattr(obj, f.name))}" for f in dataclasses.fields(obj))
        return f"{type(obj).__qualname__}({fields})"
    if isinstance(obj, np.ndarray):
        return f"array({obj.dtype.str},{obj.shape},{obj.tobytes().hex()})"
    if isinstance(obj, (bool, np.bool_)):
        return repr(bool(obj))
    if isinstance(obj, (int, np.integer)):
        return repr(int(obj))
    if isinstance(obj, (float, np.floating)):
        return float(obj).hex()
    if obj is None or isinstance(obj, str):
        return repr(obj)
    if isinstance(obj, (tuple, list)):
        return "(" + ",".join(fingerprint(v) for v in obj) + ")"
    if isinstance(obj, dict):
        return "{" + ",".join(f"{fingerprint(k)}:{fingerprint(v)}" for k, v in sorted(obj.items(), key=lambda kv: repr(kv[0]))) + "}"
    raise TypeError(f"fingerprint: cannot key a function on a {type(obj).__name__}")


@functools.lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """SHA-256 of the source text of the packages that build CasADi functions (models, controller)."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in ("models", "controller"):
        for path in sorted((root / pkg).glob("*.py")):
            h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _digest(*parts: str) -> str:
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:24]


@functools.cache
def _host_cpu() -> str:
    """What identifies this host's processor for code built with ``-march=native``: the machine
    type and, on Linux, the lines of /proc/cpuinfo that name the processor and its features
    (x86: vendor, model name, flags; ARM: implementer, part, features). Elsewhere the machine
    type and ``platform.processor()`` only."""
    ident = [platform.machine(), platform.processor()]
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "\n".join(ident)
    keys = ("vendor_id", "model name", "flags", "CPU implementer", "CPU architecture", "CPU variant", "CPU part",
            "Features")
    keep = {line.strip() for line in text.splitlines() if line.split(":")[0].strip() in keys}
    return "\n".join([*ident, *sorted(keep)])


def _build_parts(compiler: str, flags: tuple[str, ...]) -> tuple[str, ...]:
    """The compiler and the flags and, for ``-march=native``, the processor: a library built for
    one processor is not loaded on another that shares the cache folder."""
    return (compiler, *flags, _host_cpu()) if "-march=native" in flags else (compiler, *flags)


def function_key(name: str, *parts: object) -> str:
    """The cache key of function ``name`` built from ``parts`` by this code and CasADi version."""
    return _digest(name, ca.__version__, source_fingerprint(), fingerprint(parts))


def cached_function(name: str, build: Callable[[], ca.Function], *parts: object) -> tuple[ca.Function, str]:
    """``(build(), key)``, or the function saved by an earlier call with the same key.

    ``parts`` must determine the function completely (with the code): the machine, the settings
    that enter it. A file that cannot be read back (truncated, another CasADi) is rebuilt and
    replaced; an unwritable cache folder only means the next call builds again.
    """
    key = function_key(name, *parts)
    folder = cache_dir()
    path = folder / f"{name}-{key}.casadi"
    if path.exists():
        try:
            return ca.Function.load(str(path)), key
        except RuntimeError:
            pass  # unreadable: built again below, and the file replaced
    f = build()
    try:
        atomic_write(path, lambda tmp: f.save(str(tmp)))
    except (OSError, RuntimeError):
        pass  # an unwritable cache: built again next time
    return f, key


def _read_index(path: Path) -> str | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return text if len(text) == 24 and all(c in "0123456789abcdef" for c in text) else None


class CompiledFunction:
    """A compiled ``casadi.Function`` with dense inputs and outputs, evaluated in batches.

    ``key``: the function's :func:`cached_function` key; an index file under it names the
    shared object, so the C source is generated only when the index or the library is missing.
    """

    def __init__(self, f: ca.Function, flags: tuple[str, ...] = DEFAULT_FLAGS, key: str | None = None):
        for k in range(f.n_in()):
            if not f.sparsity_in(k).is_dense():
                raise ValueError(f"{f.name()}: input {f.name_in(k)} must be dense")
        for k in range(f.n_out()):
            if not f.sparsity_out(k).is_dense():
                raise ValueError(f"{f.name()}: output {f.name_out(k)} must be dense")
        self.function = f
        self.name = f.name()
        compiler = find_compiler()
        folder = cache_dir()
        # with a function key, a small index file names the library: no source is generated on a
        # hit, and the library itself stays keyed by its source (shared across code edits that
        # do not change the function)
        build = _build_parts(compiler, tuple(flags))
        index = folder / f"{self.name}-{_digest(key, *build)}.key" if key is not None else None
        so_key = _read_index(index) if index is not None else None
        source = None
        if so_key is None or not (folder / f"{self.name}-{so_key}.so").exists():
            source = generate_source(f)
            so_key = _digest(source, *build)
        self.path = folder / f"{self.name}-{so_key}.so"
        self.compiled_now = False
        if not self.path.exists():
            self._compile(source, compiler, flags, folder)
            self.compiled_now = True
        if index is not None and source is not None:
            try:
                atomic_write_text(index, so_key)
            except OSError:
                pass  # an unwritable cache: the source is generated again next time
        self._lib = ctypes.CDLL(str(self.path))
        self._grid = getattr(self._lib, f"{self.name}_grid")
        self._grid.restype = ctypes.c_int
        self._grid.argtypes = [ctypes.c_longlong, ctypes.c_longlong] + [ctypes.c_void_p] * 4
        self.nnz_in = [f.nnz_in(k) for k in range(f.n_in())]
        self.nnz_out = [f.nnz_out(k) for k in range(f.n_out())]
        self._out_offsets = [int(v) for v in np.cumsum([0, *self.nnz_out[:-1]])] if self.nnz_out else []
        self._nnz_out_total = int(sum(self.nnz_out))
        self._in_ptr_type = ctypes.c_void_p * max(f.n_in(), 1)
        self._out_ptr_type = ctypes.c_void_p * max(f.n_out(), 1)

    def _compile(self, source: str, compiler: str, flags: tuple[str, ...], folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
            c_file = Path(tmp) / f"{self.name}.c"
            c_file.write_text(source)
            so_tmp = Path(tmp) / f"{self.name}.so"
            cmd = [compiler, *flags, "-o", str(so_tmp), str(c_file), "-lm"]
            try:
                proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            except (OSError, subprocess.TimeoutExpired) as err:
                raise CompilerUnavailable(f"{compiler} could not be run: {err}") from err
            if proc.returncode != 0:
                raise CompilerUnavailable(
                    f"{compiler} failed on {self.name} (exit {proc.returncode}): {proc.stderr.strip()[:400]}"
                )
            os.replace(so_tmp, self.path)

    def __call__(self, inputs: list[np.ndarray], n: int) -> list[np.ndarray]:
        """Evaluate on ``n`` points; ``inputs[k]`` is float64 of shape (n, nnz_in[k]) or (1, nnz_in[k])
        (broadcast to every point)."""
        strides = [0 if x.shape[0] == 1 and n != 1 else m for x, m in zip(inputs, self.nnz_in)]
        return self.grid(inputs, [0] * len(inputs), strides, 1, n)

    def grid(self, inputs: list[np.ndarray], s_outer: list[int], s_inner: list[int], n_outer: int, n_inner: int) -> list[np.ndarray]:
        """Evaluate on an n_outer x n_inner grid of points; outputs have shape (n_outer * n_inner, nnz).

        Input k of point (o, i) is ``inputs[k].ravel()[o * s_outer[k] + i * s_inner[k]:][:nnz_in[k]]``
        (strides in numbers, not bytes); the caller guarantees the arrays are large enough.
        """
        n = n_outer * n_inner
        # one buffer for all outputs: a single address look-up, contiguous (n, nnz) views
        buf = np.empty(n * self._nnz_out_total)
        base = buf.ctypes.data
        outs = [buf[n * o : n * (o + m)].reshape(n, m) for o, m in zip(self._out_offsets, self.nnz_out)]
        out_ptrs = self._out_ptr_type(*[base + 8 * n * o for o in self._out_offsets])
        ins = [x if x.flags.c_contiguous and x.dtype == np.float64 else np.ascontiguousarray(x, dtype=np.float64) for x in inputs]
        for x, so, si, m in zip(ins, s_outer, s_inner, self.nnz_in):
            if n and (n_outer - 1) * so + (n_inner - 1) * si + m > x.size:
                raise ValueError(f"{self.name}: input of {x.size} numbers too small for the grid")
        in_ptrs = self._in_ptr_type(*[x.ctypes.data for x in ins])
        so_arr = (ctypes.c_longlong * max(len(ins), 1))(*s_outer)
        si_arr = (ctypes.c_longlong * max(len(ins), 1))(*s_inner)
        flag = self._grid(n_outer, n_inner, in_ptrs, so_arr, si_arr, out_ptrs)
        if flag != 0:
            raise RuntimeError(f"{self.name}: generated code returned {flag}")
        return outs


class FastFunction:
    """One-point evaluation of a ``casadi.Function`` through generated C, without allocation.

    :class:`hexapod.models.model.NumericFunction` checks and reshapes its inputs and allocates its
    outputs on every call (tens of microseconds); a real-time loop calls the same function with
    the same shapes thousands of times. Here the inputs and outputs are preallocated float64
    buffers: write ``inputs[k][:]``, call, read ``outputs[k]`` (matrices are views in the right
    layout; they are overwritten by the next call). Compilation and the on-disk cache are those
    of :class:`CompiledFunction`; without a C compiler the CasADi virtual
    machine is used (same numbers, slower) after a warning.
    """

    def __init__(self, f: ca.Function, flags: tuple[str, ...] = DEFAULT_FLAGS, backend: str = "auto", key: str | None = None):
        if backend not in ("auto", "compiled", "vm"):
            raise ValueError(f"backend = {backend!r}: expected one of auto, compiled, vm")
        f = densified(f)
        self.function = f
        self.name = f.name()
        self.inputs = [np.zeros(f.nnz_in(k)) for k in range(f.n_in())]
        """Flat input buffers (column-major for matrices)."""
        ends = np.cumsum([0] + [f.nnz_out(k) for k in range(f.n_out())])
        self.output_buffer = np.zeros(int(ends[-1]))
        """All outputs, one after the other (one gather can take from several)."""
        self.flat_outputs = [self.output_buffer[a:b] for a, b in zip(ends[:-1], ends[1:])]
        """Flat output buffers (column-major for matrices; views of ``output_buffer``); ``outputs``
        are views of them."""
        self.outputs = [
            buf if f.size2_out(k) == 1 else buf.reshape(f.size2_out(k), f.size1_out(k)).T
            for k, buf in enumerate(self.flat_outputs)
        ]
        """Output buffers: vectors of shape (n,), matrices of shape (rows, cols) (views)."""
        self.backend = "vm"
        self._c_call: Callable[[], int] | None = None
        if backend in ("auto", "compiled"):
            try:
                self._bind(CompiledFunction(f, flags=flags, key=key))
                self.backend = "compiled"
            except CompilerUnavailable as err:
                if backend == "compiled":
                    raise
                warn_no_compiler(err)

    @classmethod
    def cached(cls, name: str, build: Callable[[], ca.Function], parts: tuple[object, ...],
               flags: tuple[str, ...] = DEFAULT_FLAGS, backend: str = "auto") -> "FastFunction":
        """The FastFunction of ``build()`` through :func:`cached_function` (``parts`` as there)."""
        f, key = cached_function(name, build, *parts)
        return cls(f, flags, backend, key=key)

    def _bind(self, compiled: CompiledFunction) -> None:
        lib = ctypes.CDLL(str(compiled.path))
        fn = getattr(lib, self.name)
        work = getattr(lib, f"{self.name}_work")
        sizes = [ctypes.c_longlong() for _ in range(4)]
        work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
        work(*[ctypes.byref(s) for s in sizes])
        sz_arg, sz_res, sz_iw, sz_w = (max(int(s.value), 1) for s in sizes)
        f = self.function
        # the generated code uses arg[n_in:], res[n_out:] as scratch for its sub-functions
        self._arg = (ctypes.c_void_p * max(sz_arg, f.n_in()))(*[b.ctypes.data for b in self.inputs])
        self._res = (ctypes.c_void_p * max(sz_res, f.n_out()))(*[b.ctypes.data for b in self.flat_outputs])
        self._iw = np.zeros(sz_iw, dtype=np.int64)
        self._w = np.zeros(sz_w)
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        self._lib = lib  # keeps the library loaded
        args = (ctypes.addressof(self._arg), ctypes.addressof(self._res), self._iw.ctypes.data, self._w.ctypes.data, 0)
        self._c_call = lambda: fn(*args)

    def __call__(self) -> list[np.ndarray]:
        """Evaluate at the current ``inputs``; returns ``outputs``."""
        if self._c_call is not None:
            if self._c_call() != 0:
                raise RuntimeError(f"{self.name}: generated code returned an error")
        else:
            f = self.function
            res = f.call([ca.DM(ca.Sparsity.dense(*f.size_in(k)), b) for k, b in enumerate(self.inputs)])
            for buf, r in zip(self.flat_outputs, res):
                buf[:] = np.asarray(r.nonzeros())
        return self.outputs


def densified(f: ca.Function) -> ca.Function:
    """``f`` with dense inputs and outputs (the layout the generated drivers expect)."""
    if all(f.sparsity_in(k).is_dense() for k in range(f.n_in())) and all(
        f.sparsity_out(k).is_dense() for k in range(f.n_out())
    ):
        return f
    args = [ca.MX.sym(f.name_in(k), *f.size_in(k)) for k in range(f.n_in())]
    outs = [ca.densify(o) for o in f.call(args)]
    return ca.Function(f.name(), args, outs, f.name_in(), f.name_out())
