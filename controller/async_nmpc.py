"""The NMPC in a process of its own: the 1 kHz loop never waits for a solve.

>>> nmpc = AsyncNMPC(scenario, "rti", mode="realtime")        # starts the worker process
>>> loop = ControlLoop(model, scenario, "rti", theta0=theta0, nmpc=nmpc)
>>> ...                                                         # loop.step(...) at 1 kHz
>>> nmpc.close()                                                # or ``with AsyncNMPC(...) as nmpc:``

The worker (``multiprocessing``, ``spawn``) builds its own :class:`~hexapod.controller.mpc.NMPC`
from the scenario (its machine and ``[mpc]`` settings) and answers requests over a pipe: a
request is the state estimate and the references of one NMPC step, the answer the step's plan
(predicted states, forces, slacks), status and solve time. Nothing binds a socket.

:meth:`AsyncNMPC.step` has the contract of :meth:`NMPC.step` (``ControlLoop`` takes it through
its ``nmpc=`` argument: ``dt``, ``N``, ``method``, ``failures``, ``fallbacks``, ``force_limit``,
``step``, ``gravity_compensation``), with one NMPC interval of latency, compensated:

- call j returns the plan the worker solved during the previous interval *for now*: from the
  state predicted for t_j at call j-1 (:meth:`AsyncNMPC.forward_request`: the plan returned
  then, one stage on, plus the position deviation of the estimate from it) and the references
  one stage on. Then it sends the request for call j+1, predicted from this call's plan and
  estimate;
- a plan that arrives late is used shifted by the intervals it is late (stage k now is its stage
  k + age, the last stage repeated, as ``NMPC`` shifts a solution for its fallback);
- the first call has no plan for now: it solves from the estimate and waits for that solve
  (the machine is at rest at start-up).

Spreading a call's work over neighbouring drive cycles (``ControlLoop(spread=True)`` does it):
:meth:`AsyncNMPC.poll` takes an answer that has arrived before the call that uses it (the call
then only builds its step from it), and ``step(..., defer_request=True)`` keeps the request for
the next call (its prediction and sending) until :meth:`AsyncNMPC.send_request`, e.g. a drive
cycle or two later. Neither changes what is solved: the same request, the same plan for the same
call (lockstep: bit for bit); a deferred request not sent by the next call is sent at its start
(too late for it in real time: that call falls back on the shifted plan).

Modes:

- ``"lockstep"`` -- every call first waits for the answer to the previous call's request: the
  results are deterministic (the very ``NMPC.step`` of the predicted state and references, one
  call later) and the solve overlaps whatever the caller does between two calls (the nine drive
  cycles of the HIL in between, on the other core).
- ``"realtime"`` -- a call never waits (except the first): it takes what has arrived. A request
  is sent only when the worker is idle (``skipped`` counts the calls whose request was not sent
  because the previous one was still being solved).

Stale or missing plans never reach the command as NaN or out of bounds (``NMPC``'s rules, on
this side of the pipe): a plan is accepted only if every value is finite (forces clipped to
``force_limit``); a call without a fresh plan (the worker late, failed or dead) is a *fallback*
on the newest plan shifted by its full age, counted in ``fallbacks``, ``late`` and ``failures``;
after ``failure_limit`` consecutive fallbacks, or when the plan is ``N`` intervals old, or when
no plan exists, the status is ``STOP`` (the caller makes a controlled stop; the command is
gravity compensation at the estimate). The worker's own outcomes (``fallback``/``stop`` of its
NMPC, its solver failures) are passed on and added to the counts.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import threading
import time
import traceback
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from hexapod.models import Model
from hexapod.models.codegen import FastFunction
from hexapod.models.exceptions import InputError, NMPCWorkerError

from .mpc import METHODS, STEP_OUTCOMES, MPCStatus, MPCStep, check_step_inputs
from .scenario import Scenario

__all__ = ["AsyncNMPC", "MODES"]

MODES = ("lockstep", "realtime")

_READY_TIMEOUT = 120.0
"""s to wait for the worker to build its NMPC (it compiles nothing when the cache is warm)."""


@dataclass
class _Plan:
    """One answer of the worker, checked."""

    call: int
    """Index of the call whose estimate it was computed from."""
    status: MPCStatus
    plan: np.ndarray
    Q_plan: np.ndarray
    slacks: np.ndarray
    solve_time: float
    iterations: int
    solver_status: str


_HEADER = 8
"""Answer header (float64): seq begin, call, status index (-1: the NMPC raised), solve time,
iterations, worker failures, worker fallbacks, length of the status text; seq end is the last
value of the block."""
_TEXT = 96
"""Bytes for the solver's status text (or the exception) after the numbers."""


def _answer_size(N: int) -> int:
    return _HEADER + (N + 1) * 12 + N * 6 + N * 5 + _TEXT // 8 + 1


def _decode_request(buf: bytes, N: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    v = np.frombuffer(buf, dtype=float)
    n = (N + 1) * 6
    return int(v[0]), v[1:13].copy(), v[13:13 + n].reshape(N + 1, 6).copy(), v[13 + n:13 + 2 * n].reshape(N + 1, 6).copy()


def _write_answer(block: np.ndarray, N: int, call: int, code: int, solve_time: float, iterations: int, failures: int,
                  fallbacks: int, text: str, plan: np.ndarray | None = None, Q_plan: np.ndarray | None = None,
                  slacks: np.ndarray | None = None) -> None:
    """Into the shared answer block, seqlock order: the sequence number first, the data, the
    sequence number again last (the reader takes the data only when both match its request)."""
    n_plan, n_Q, n_slack = (N + 1) * 12, N * 6, N * 5
    raw = text.encode(errors="replace")[:_TEXT]
    block[0] = call
    block[1:_HEADER] = (call, code, solve_time, iterations, failures, fallbacks, len(raw))
    if plan is not None:
        o = _HEADER
        block[o:o + n_plan] = plan.ravel()
        block[o + n_plan:o + n_plan + n_Q] = Q_plan.ravel()
        block[o + n_plan + n_Q:o + n_plan + n_Q + n_slack] = slacks.ravel()
    o = _HEADER + n_plan + n_Q + n_slack
    text_area = block[o:o + _TEXT // 8].view(np.uint8)
    text_area[:len(raw)] = np.frombuffer(raw, dtype=np.uint8)
    block[-1] = call


_POLL = 100e-6
"""Real time: the worker looks for a new request this often (s); the NMPC interval leaves it
far more time than the wake-up costs, and the 1 kHz side sends without a system call."""
_STOP = -2.0


def _worker(conn: Any, shared: Any, requests: Any, scenario: Scenario, method: str, backend: str, cpu: int | None,
            lockstep: bool) -> None:
    """The worker process: build the NMPC, then answer requests until told to stop.

    A request is one float64 buffer [call, x (12), q_ref, dq_ref]: lockstep, on the pipe (an
    empty one ends the worker); real time, in the shared request block [sequence, request],
    looked at every :data:`_POLL` s (the sequence :data:`_STOP` ends the worker). The answer goes
    into the shared answer block (:func:`_write_answer`), so that the 1 kHz side sees it without
    a system call; lockstep, one byte on the pipe also tells that it is there. After each answer
    the worker runs the RTI's preparation phase for the next request (``NMPC.prepare``), so a
    request costs it only the feedback phase (its answer's solve time).
    """
    block = np.frombuffer(shared, dtype=float)
    req = np.frombuffer(requests, dtype=float)
    parent = os.getppid()
    try:
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
        from .mpc import NMPC

        model = Model(scenario.machine)
        nmpc = NMPC(model, scenario.mpc, method, backend)
        conn.send(("ready", nmpc.N, nmpc.dt, nmpc.force_limit, os.getpid()))
    except BaseException as err:  # reported to the caller
        conn.send(("error", f"building the NMPC failed: {err!r}\n{traceback.format_exc()}"))
        return
    ocp, N = nmpc.ocp, nmpc.N
    last = -1.0  # the value the caller wrote before the start (not read here: a request may already be in)
    while True:
        if lockstep:
            try:
                buf = conn.recv_bytes()
            except (EOFError, OSError):
                return
            if not buf:
                return
        else:
            seq = float(req[0])
            if seq == last:
                if os.getppid() != parent:
                    return  # the parent is gone
                time.sleep(_POLL)
                continue
            if seq == _STOP:
                return
            last = seq
            buf = req[1:].tobytes()
        call, x_hat, q_ref, dq_ref = _decode_request(buf, N)
        try:
            st = nmpc.step(x_hat, q_ref, dq_ref)
            w = nmpc.solution
            slacks = np.zeros((N, 5))
            if w is not None and st.status != MPCStatus.STOP:
                slacks[:] = ocp.slacks(w)
            slacks[0] = st.slack
            _write_answer(block, N, call, int(st.status), st.solve_time, st.iterations, nmpc.failures,
                          nmpc.fallbacks, str(st.solver_status), st.plan, st.Q_plan, slacks)
        except Exception as err:  # the NMPC raised: answered with status index -1, not fatal
            _write_answer(block, N, call, -1, 0.0, 0, nmpc.failures, nmpc.fallbacks, repr(err))
        if lockstep:
            try:
                conn.send_bytes(b"\x01")
            except (EOFError, OSError):
                return
        nmpc.prepare()  # the next request's preparation phase (RTI), while the caller works


class AsyncNMPC:
    """:class:`~hexapod.controller.mpc.NMPC` solved in a worker process (module docstring)."""

    def __init__(self, scenario: Scenario, method: str = "rti", *, mode: str = "realtime", model: Model | None = None,
                 backend: str = "auto", cpu: int | None = None, start_method: str = "auto"):
        if method not in METHODS:
            raise InputError(f"solver = {method!r}: expected one of {', '.join(METHODS)}")
        if mode not in MODES:
            raise InputError(f"mode = {mode!r}: expected one of {', '.join(MODES)}")
        self.scenario = scenario
        self.method = method
        self.mode = mode
        self.settings = scenario.mpc
        self.N = int(scenario.mpc.horizon)
        self.dt = float(scenario.mpc.step)
        self.force_limit = float(scenario.machine.limits.force)
        self.failure_limit = int(scenario.mpc.failure_limit)
        self.failures = 0
        """Solver failures in the worker + calls without a fresh plan + worker errors."""
        self.fallbacks = 0
        """Calls that returned a shifted older plan (the worker's own fallbacks included)."""
        self.late = 0
        """Calls at which the plan of the previous call had not arrived (realtime)."""
        self.skipped = 0
        """Calls whose request was not sent: the worker was still solving the previous one."""
        self.rejected = 0
        """Answers refused on this side (not finite, wrong size) or failures the worker reported."""
        self.last_rejection: str | None = None
        self.worker_error: str | None = None
        """Why the worker stopped answering (None while it works)."""
        self.consecutive_failures = 0
        self._worker_failures = 0
        self._worker_fallbacks = 0
        self._main_failures = 0
        self._main_fallbacks = 0
        self._calls = 0
        self._outstanding: int | None = None
        self._deferred: tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        """The request kept by ``step(defer_request=True)``: (call, x_hat, q_ref, dq_ref, plan)."""
        N = self.N
        self._shift_plan = [np.minimum(np.arange(N + 1) + a, N) for a in range(N + 1)]
        self._shift_Q = [np.minimum(np.arange(N) + a, N - 1) for a in range(N + 1)]
        self._latest: _Plan | None = None
        model = Model(scenario.machine) if model is None else model
        self._gc = FastFunction(model.sym.gravity_compensation, backend=backend)
        if start_method == "auto":
            # fork starts without re-importing anything (spawn re-imports casadi & co.); it is
            # safe only while this process has no other thread
            start_method = "fork" if "fork" in mp.get_all_start_methods() and threading.active_count() == 1 else "spawn"
        self.start_method = start_method
        ctx = mp.get_context(start_method)
        self._conn, child = ctx.Pipe(duplex=True)
        size = _answer_size(N)
        self._shared = ctx.RawArray(ctypes.c_double, size)
        self._block = np.frombuffer(self._shared, dtype=float)
        self._block[0] = self._block[-1] = -1.0
        self._request_buf = np.empty(1 + 12 + 2 * (N + 1) * 6)
        self._requests = ctx.RawArray(ctypes.c_double, 1 + self._request_buf.size)
        self._req_block = np.frombuffer(self._requests, dtype=float)
        self._req_block[0] = -1.0
        self._proc = ctx.Process(target=_worker, args=(child, self._shared, self._requests, scenario, method, backend, cpu,
                                                       mode == "lockstep"), name="hexapod-nmpc", daemon=True)
        self._proc.start()
        child.close()
        self._ready = False
        self.worker_pid: int | None = None
        self._finalizer = weakref.finalize(self, _shutdown, self._conn, self._proc, self._req_block)

    # -- the worker ---------------------------------------------------------------------------------
    def wait_ready(self, timeout: float = _READY_TIMEOUT) -> None:
        """Wait until the worker has built its NMPC (the first :meth:`step` does it anyway)."""
        if self._ready:
            return
        if not self._conn.poll(timeout):
            raise NMPCWorkerError(f"the NMPC worker did not start within {timeout:g} s")
        msg = self._conn.recv()
        if msg[0] != "ready":
            self.worker_error = msg[1]
            raise NMPCWorkerError(f"the NMPC worker failed: {msg[1]}")
        _, N, dt, force_limit, pid = msg
        if (N, dt, force_limit) != (self.N, self.dt, self.force_limit):
            raise NMPCWorkerError(f"the NMPC worker's horizon, step, force limit {N, dt, force_limit} differ from the settings' "
                               f"{self.N, self.dt, self.force_limit}")
        self.worker_pid = int(pid)
        self._ready = True

    def close(self) -> None:
        """Stop the worker (idempotent)."""
        self._finalizer()

    def __enter__(self) -> "AsyncNMPC":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def alive(self) -> bool:
        return self._proc.is_alive() and self.worker_error is None

    def _send(self, request: np.ndarray) -> None:
        call = int(request[0])
        if self.mode == "realtime":
            # the data, then the sequence number (the worker reads when the number changes; it is
            # idle: nothing is outstanding when a request is written)
            blk = self._req_block
            blk[1:] = request
            blk[0] = call
            self._outstanding = call
            return
        try:
            self._conn.send_bytes(request)
            self._outstanding = call
        except (OSError, ValueError) as err:
            self._dead(f"request not sent: {err!r}")

    def _dead(self, why: str) -> None:
        if self.worker_error is None:
            self.worker_error = why
        self._outstanding = None

    def _receive(self, timeout: float | None) -> None:
        """Take the answer to the outstanding request if it is in the shared block (timeout None:
        no system call), or wait up to timeout s for it (lockstep: the worker's notice on the
        pipe). One request is outstanding at a time: there is at most one answer."""
        call = self._outstanding
        if call is None:
            return
        block = self._block
        if timeout and self.mode == "lockstep":
            try:
                if not self._conn.poll(timeout):
                    if not self._proc.is_alive():
                        self._dead(f"the worker process ended (exit code {self._proc.exitcode})")
                    return
                self._conn.recv_bytes()
            except (EOFError, OSError) as err:
                self._dead(f"the worker's pipe closed: {err!r}")
                return
        elif timeout:
            end = time.perf_counter() + timeout
            while block[-1] != call:
                if not self._proc.is_alive():
                    self._dead(f"the worker process ended (exit code {self._proc.exitcode})")
                    return
                if time.perf_counter() > end:
                    return
                time.sleep(5e-5)
        if block[-1] != call:
            return
        v = block.copy()
        if v[0] != call or v[-1] != call:
            return  # being written (cannot happen with one request at a time)
        self._outstanding = None
        self._accept(v)

    def _accept(self, v: np.ndarray) -> None:
        N = self.N
        n_plan, n_Q, n_slack = (N + 1) * 12, N * 6, N * 5
        call, code = int(v[1]), int(v[2])
        self._worker_failures, self._worker_fallbacks = int(v[5]), int(v[6])
        o = _HEADER + n_plan + n_Q + n_slack
        text = v[o:o + _TEXT // 8].view(np.uint8)[:int(v[7])].tobytes().decode(errors="replace")
        if code not in STEP_OUTCOMES:
            self.rejected += 1
            self._main_failures += 1
            self.last_rejection = text
            return
        data = v[_HEADER:o]
        if not np.isfinite(data).all():
            self.rejected += 1
            self._main_failures += 1
            self.last_rejection = "not finite"
            return
        if self._latest is not None and call <= self._latest.call:
            return  # older than the plan held (cannot happen with one request at a time)
        plan = data[:n_plan].reshape(N + 1, 12)
        Q_plan = data[n_plan:n_plan + n_Q].reshape(N, 6)
        np.clip(Q_plan, -self.force_limit, self.force_limit, out=Q_plan)
        self._latest = _Plan(call, MPCStatus(code), plan, Q_plan, data[n_plan + n_Q:].reshape(N, 5), float(v[3]), int(v[4]), text)

    # -- the NMPC's interface -----------------------------------------------------------------------
    prepares = False
    """The worker prepares by itself after each answer: :meth:`prepare` has nothing to do."""
    splits = True
    """:meth:`poll`, ``step(defer_request=True)`` and :meth:`send_request` split a step."""

    def prepare(self) -> bool:
        return False

    def gravity_compensation(self, q: np.ndarray) -> np.ndarray:
        """Forces holding the platform at pose q (computed here, not in the worker)."""
        self._gc.inputs[0][:] = q
        return np.clip(self._gc()[0], -self.force_limit, self.force_limit).copy()

    def prime(self, x_hat: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray) -> None:
        """Solve the plan for the first call now, from ``x_hat`` and the references of the first
        call (e.g. ``loop.estimator.x`` and ``loop.references(0.0)`` right after the loop is
        built), and wait for it: the first :meth:`step` then returns it at once (as the plan
        predicted for now by a call before it, with the deviation of that call's estimate carried
        into the next request) instead of waiting for a solve in the first cycle."""
        if self._calls or self._latest is not None:
            raise NMPCWorkerError("prime: only before the first step")
        x_hat, q_ref, dq_ref = self._checked(x_hat, q_ref, dq_ref)
        self.wait_ready()
        self._solve_now(0, x_hat, q_ref, dq_ref)
        if self._latest is None:
            raise NMPCWorkerError(f"prime: no plan from the worker ({self.worker_error or self.last_rejection})")

    def _solve_now(self, call: int, x_hat: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray) -> None:
        """Request the plan of this call from these inputs and wait for it."""
        buf = self._request_buf
        n = (self.N + 1) * 6
        buf[0] = call
        buf[1:13] = x_hat
        buf[13:13 + n] = q_ref.ravel()
        buf[13 + n:] = dq_ref.ravel()
        self._send(buf)
        self._receive(timeout=_READY_TIMEOUT)

    def _checked(self, x_hat: Any, q_ref: Any, dq_ref: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The inputs as float arrays, checked (InputError naming the bad value, as NMPC.step)."""
        return check_step_inputs(self.N, x_hat, q_ref, dq_ref)

    def forward_request(self, x_hat: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray,
                        plan: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What is solved for the next call: (x_pred, q_ref, dq_ref) one NMPC interval ahead.

        ``plan`` is the plan returned now (stage 0 = now). The state one interval ahead is its
        stage 1 with the current position deviation x_hat[:6] - plan[0, :6] carried over; the
        velocity deviation is not carried (the drives' servo takes it out within the interval;
        carrying it too made the closed loop diverge on figure8, and plan[1] alone -- no feedback
        of the estimate at all -- is not a controller). The references are this call's, one stage
        on, the stage after the horizon extrapolated (q_N + dt dq_N, 2 dq_N - dq_(N-1)).
        """
        buf = np.empty_like(self._request_buf)
        self._fill_forward(buf, -1, x_hat, q_ref, dq_ref, plan)
        n = (self.N + 1) * 6
        return buf[1:13], buf[13:13 + n].reshape(self.N + 1, 6), buf[13 + n:].reshape(self.N + 1, 6)

    def _fill_forward(self, buf: np.ndarray, call: int, x_hat: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray,
                      plan: np.ndarray) -> None:
        dt, N = self.dt, self.N
        n = (N + 1) * 6
        buf[0] = call
        x = buf[1:13]
        x[:] = plan[1]
        x[:6] += x_hat[:6] - plan[0, :6]
        q = buf[13:13 + n].reshape(N + 1, 6)
        dq = buf[13 + n:].reshape(N + 1, 6)
        q[:N] = q_ref[1:]
        dq[:N] = dq_ref[1:]
        np.multiply(dq_ref[N], dt, out=q[N])
        q[N] += q_ref[N]
        np.multiply(dq_ref[N], 2.0, out=dq[N])
        dq[N] -= dq_ref[N - 1]

    def poll(self) -> bool:
        """Take the answer to the outstanding request if it has arrived (never waits; real time:
        no system call); :meth:`step` does the same for an answer not taken yet. Returns True when a plan
        was taken now. Calling it between two calls (e.g. in the drive cycle before the one that
        calls :meth:`step`) moves that work out of the call's cycle; the plan used is the same."""
        if self._outstanding is None or self.worker_error is not None or not self._ready:
            return False
        if self.mode == "lockstep":
            # the worker's notice on the pipe goes with the answer: taken together, or the next
            # call would take the notice for its own answer
            try:
                if not self._conn.poll(0):
                    return False
            except (EOFError, OSError) as err:
                self._dead(f"the worker's pipe closed: {err!r}")
                return False
            self._receive(timeout=_READY_TIMEOUT)  # the notice is there: no wait
        else:
            self._receive(timeout=None)
        return self._outstanding is None

    @property
    def request_pending(self) -> bool:
        """A request kept by ``step(defer_request=True)`` waits for :meth:`send_request`."""
        return self._deferred is not None

    def send_request(self) -> bool:
        """Predict and send the request kept by the last ``step(defer_request=True)`` (what that
        step would have sent itself). Returns True when a request was sent."""
        d = self._deferred
        if d is None:
            return False
        self._deferred = None
        if self.worker_error is not None:
            return False
        if self._outstanding is not None:  # cannot happen: a request is kept only when none is outstanding
            self.skipped += 1
            return False
        call, x_hat, q_ref, dq_ref, plan = d
        self._fill_forward(self._request_buf, call, x_hat, q_ref, dq_ref, plan)
        self._send(self._request_buf)
        return True

    def step(self, x_hat: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, *, defer_request: bool = False) -> MPCStep:
        """Return the plan for now (solved one call ago); send the request for the next call
        (``defer_request=True``: keep it for :meth:`send_request`)."""
        t0 = time.perf_counter()
        if defer_request is not True and defer_request is not False:
            raise InputError(f"defer_request = {defer_request!r}: expected True or False")
        call = self._calls
        x_hat, q_ref, dq_ref = self._checked(x_hat, q_ref, dq_ref)
        if self._deferred is not None:
            self.send_request()  # the previous call's request, not sent since: it goes now
        self._calls += 1
        if not self._ready and self.worker_error is None:
            try:
                self.wait_ready()
            except NMPCWorkerError as err:
                self._dead(str(err))
        if self.worker_error is None and self._outstanding is not None:
            self._receive(timeout=_READY_TIMEOUT if self.mode == "lockstep" else None)
        if self.worker_error is None and self._latest is None and self._outstanding is None:
            self._solve_now(call, x_hat, q_ref, dq_ref)  # the first call: no plan for now exists
        st = self._command(call, x_hat)
        if st.status != MPCStatus.STOP and self.worker_error is None:
            if self._outstanding is None:
                if defer_request:
                    # copies: the caller may reuse its arrays before the request is sent
                    self._deferred = (call + 1, x_hat.copy(), q_ref.copy(), dq_ref.copy(), st.plan.copy())
                else:
                    self._fill_forward(self._request_buf, call + 1, x_hat, q_ref, dq_ref, st.plan)
                    self._send(self._request_buf)
            else:
                self.skipped += 1
        call_time = time.perf_counter() - t0
        st.extra["call_time"] = call_time
        if st.extra.get("age") != 0:
            st.solve_time = call_time
        return st

    def _command(self, call: int, x_hat: np.ndarray) -> MPCStep:
        """The step for call ``call`` from the plan held (NMPC's outcome rules, module docstring)."""
        p = self._latest
        N = self.N
        age = N if p is None else call - p.call
        fresh = p is not None and age == 0
        if fresh:
            status = p.status
            self.consecutive_failures = 0 if (status == MPCStatus.SOLVED or status == MPCStatus.INACCURATE) else self.consecutive_failures + 1
        else:
            self._main_failures += 1
            self.consecutive_failures += 1
            if p is not None:
                self.late += 1
            status = MPCStatus.FALLBACK
        if p is None or p.status == MPCStatus.STOP or age >= N or (not fresh and self.consecutive_failures >= self.failure_limit):
            status = MPCStatus.STOP
        if status == MPCStatus.STOP:
            Q_g = self.gravity_compensation(x_hat[:6])
            plan = np.tile(x_hat, (N + 1, 1))
            Q_plan = np.tile(Q_g, (N, 1))
            slack = np.zeros(5)
            Q = Q_g
        else:
            if not fresh:
                self._main_fallbacks += 1
            if age == 0:
                plan, Q_plan, slack = p.plan, p.Q_plan, p.slacks[0]
            else:
                # a late plan, shifted by its age: stage k now is its stage k + age (the last
                # stage repeated), as NMPC shifts a solution for its fallback
                plan = p.plan[self._shift_plan[age]]
                Q_plan = p.Q_plan[self._shift_Q[age]]
                slack = p.slacks[min(age, N - 1)]
            Q = Q_plan[0].copy()
        self.failures = self._worker_failures + self._main_failures
        self.fallbacks = self._worker_fallbacks + self._main_fallbacks
        if p is None:
            return MPCStep(status=status, Q=Q, x_next=plan[1].copy(), plan=plan, Q_plan=Q_plan, slack=slack,
                           solve_time=0.0, iterations=0, solver_status="no plan", extra={"age": None})
        return MPCStep(status=status, Q=Q, x_next=plan[1].copy(), plan=plan.copy(), Q_plan=Q_plan.copy(), slack=slack.copy(),
                       solve_time=p.solve_time, iterations=p.iterations, solver_status=p.solver_status,
                       extra={"age": age, "worker_solve_time": p.solve_time})


def _shutdown(conn: Any, proc: Any, requests: np.ndarray) -> None:
    requests[0] = _STOP
    try:
        conn.send_bytes(b"")
    except (OSError, ValueError):
        pass
    proc.join(timeout=5.0)
    if proc.is_alive():
        proc.kill()
        proc.join(timeout=5.0)
    try:
        conn.close()
    except OSError:
        pass
