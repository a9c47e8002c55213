"""Worker side of the protocol: the solver interface and the loop that serves the benchmark.

A worker script defines one :class:`IkSolver` and calls :func:`serve` with it. The loop reads
a request from stdin, answers on stdout, and times each solver step with
``time.perf_counter`` around :meth:`IkSolver.step` only: decoding, the conversion of the
wire's arrays into the library's types (:meth:`IkSolver.prepare`) and encoding are outside
the timed region. Garbage collection is off while serving and runs (untimed) at each
``reset`` and ``block``.

The protocol's stdout is a private duplicate: file descriptor 1 is pointed at stderr, so
whatever a C++ library prints cannot corrupt a frame.
"""

from __future__ import annotations

import gc
import importlib.metadata
import os
import platform
import sys
import time
import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable

import numpy as np

from ik_refs.protocol import (
    Block,
    BlockResult,
    Close,
    Done,
    Error,
    Init,
    Message,
    Problem,
    ProtocolError,
    Ready,
    Reset,
    Step,
    StepResult,
    read_message,
    write_message,
)


class IkSolver(ABC):
    """One IK library set up on a :class:`Problem`, stepping from a given configuration."""

    name: str = ""
    """Solver name (``ours``, ``pink``, ``placo``, ``mink``)."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.notes: list[str] = []
        """How this solver's configuration differs from the problem (printed by the
        benchmark)."""
        self.n_pairs = 0
        """Collision pairs the solver checks."""
        self.own_time_s: float | None = None
        """Set by :meth:`step` of a solver that times part of its step itself (the floor):
        reported instead of the step's wall time [s]."""

    @abstractmethod
    def versions(self) -> dict[str, str]:
        """Package -> version of what the solver runs on."""

    @abstractmethod
    def reset(self, q: np.ndarray) -> None:
        """Forget every state of earlier steps and start from ``q`` [rad]."""

    @abstractmethod
    def prepare(self, targets: np.ndarray) -> object:
        """The ``(n_tasks, 4, 4)`` world-frame targets in the library's own types (untimed)."""

    @abstractmethod
    def step(self, q: np.ndarray, targets: object) -> tuple[np.ndarray, bool]:
        """One IK step from the measured ``q`` towards ``targets`` (from :meth:`prepare`):
        ``(q_next, ok)``; on a failed solve ``(q, False)`` (hold)."""


def package_versions(names: Iterable[str]) -> dict[str, str]:
    """Installed version of each distribution (``"-"`` if absent), plus the Python."""
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "-"
    return out


def run_block(solver: IkSolver, q0: np.ndarray, targets: np.ndarray) -> BlockResult:
    """``len(targets)`` steps closed loop from ``q0``, each step timed."""
    n = len(targets)
    q_out = np.empty((n, len(q0)))
    times_s = np.empty(n)
    ok = np.empty(n)
    prepared = [solver.prepare(t) for t in targets]
    q = np.array(q0, dtype=float)
    for k in range(n):
        t0 = time.perf_counter()
        q, solved = solver.step(q, prepared[k])
        times_s[k] = _step_time_s(solver, time.perf_counter() - t0)
        q_out[k] = q
        ok[k] = 1.0 if solved else 0.0
    return BlockResult(q=q_out, step_times_s=times_s, ok=ok)


def _step_time_s(solver: IkSolver, wall_s: float) -> float:
    return wall_s if solver.own_time_s is None else solver.own_time_s


def handle(solver: IkSolver | None, message: Message) -> Message:
    """The reply to one request (``solver`` is None before ``init``)."""
    if solver is None:
        raise ProtocolError(f"{message.TYPE!r} before 'init'")
    if isinstance(message, Step):
        prepared = solver.prepare(message.targets)
        t0 = time.perf_counter()
        q_next, ok = solver.step(message.q, prepared)
        step_time_s = _step_time_s(solver, time.perf_counter() - t0)
        return StepResult(q_next=np.asarray(q_next, float), step_time_s=step_time_s, ok=ok)
    if isinstance(message, Block):
        gc.collect()
        return run_block(solver, message.q0, message.targets)
    if isinstance(message, Reset):
        solver.reset(message.q)
        gc.collect()
        return Done()
    raise ProtocolError(f"a worker does not answer {message.TYPE!r}")


def serve(factory: Callable[[Problem], IkSolver]) -> None:
    """Answer the benchmark's requests on stdin / stdout until ``close`` or end of input.

    Every failure (a malformed request, an exception in the solver) is answered with an
    ``Error`` carrying the traceback; the benchmark decides what to do with it.
    """
    out = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    sys.stdout = sys.stderr
    fd_in = sys.stdin.fileno()
    solver: IkSolver | None = None
    gc.disable()
    while True:
        try:
            message = read_message(fd_in)
        except EOFError:
            return
        except ProtocolError as exc:
            write_message(out, Error(message=f"ProtocolError: {exc}"))
            continue
        if isinstance(message, Close):
            return
        try:
            if isinstance(message, Init):
                solver = factory(message.problem)
                reply: Message = Ready(
                    solver=solver.name,
                    versions=solver.versions(),
                    notes=solver.notes,
                    n_pairs=solver.n_pairs,
                )
            else:
                reply = handle(solver, message)
        except Exception as exc:  # reported to the benchmark with its traceback
            reply = Error(message=f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")
        write_message(out, reply)
