"""Benchmark side of the protocol: start a solver's worker and talk to it in lock-step.

:data:`WORKERS` names every solver's worker module and venv (None: the project's own). A
worker runs ``python -m <module>`` with ``benchmarks/`` as its only ``PYTHONPATH`` entry and
one BLAS / OpenMP thread (all solvers alike, on a 2-core machine); its stderr goes to a
temporary file whose tail a :class:`WorkerError` carries.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TypeVar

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
    Ready,
    Reset,
    Step,
    StepResult,
    read_message,
    write_message,
)
from ik_refs.venvs import VenvUnavailableError, ensure_venv

BENCHMARKS_DIR = Path(__file__).resolve().parents[1]
INIT_TIMEOUT_S = 120.0
"""Longest a worker may take to import its library and set up the problem [s]."""
REQUEST_TIMEOUT_S = 300.0
"""Longest one request (a block of steps included) may take [s]."""

M = TypeVar("M", bound=Message)


@dataclass(frozen=True)
class WorkerSpec:
    """Where a solver's worker lives."""

    module: str
    """Worker module (``python -m``), importable from ``benchmarks/``."""
    venv: str | None
    """Name of its venv in :data:`ik_refs.venvs.SPECS`, or None for this interpreter's."""


WORKERS: dict[str, WorkerSpec] = {
    "ours": WorkerSpec("ik_refs.ours_worker", None),
    "floor": WorkerSpec("ik_refs.floor_worker", None),
    "pink": WorkerSpec("ik_refs.pink_worker", None),
    "placo": WorkerSpec("ik_refs.placo_worker", "placo"),
    "mink": WorkerSpec("ik_refs.mink_worker", "mink"),
}
"""Solver name -> its worker."""


class WorkerError(RuntimeError):
    """A worker that failed: died, timed out, or answered ``Error`` (with its stderr tail)."""

    def __init__(self, name: str, reason: str, stderr_tail: str = "") -> None:
        tail = f"\n--- {name} stderr (tail) ---\n{stderr_tail}" if stderr_tail.strip() else ""
        super().__init__(f"worker {name!r}: {reason}{tail}")
        self.name = name
        self.reason = reason


def worker_env() -> dict[str, str]:
    """The environment of every worker: this one, ``benchmarks/`` as ``PYTHONPATH``, one
    thread per BLAS / OpenMP pool."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PYTHONPATH"] = str(BENCHMARKS_DIR)
    for key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[key] = "1"
    return env


class WorkerClient:
    """One running worker. Use as a context manager (the worker is closed, then killed if it
    does not exit)."""

    def __init__(self, name: str, python: str | Path, module: str) -> None:
        self.name = name
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 (closed by close())
        self.proc = subprocess.Popen(
            [str(python), "-m", module],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            env=worker_env(),
        )
        self.ready: Ready | None = None

    def stderr_tail(self, max_chars: int = 3000) -> str:
        """The last ``max_chars`` characters the worker wrote to stderr."""
        self._stderr.flush()
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")[-max_chars:]

    def request(self, message: Message, reply_type: type[M], timeout_s: float) -> M:
        """Send ``message``, wait for its reply.

        Raises:
            WorkerError: the worker died, timed out, answered ``Error`` or the wrong type.
        """
        try:
            write_message(self.proc.stdin, message)  # type: ignore[arg-type]
            reply = read_message(self.proc.stdout.fileno(), timeout_s)  # type: ignore[union-attr]
        except (BrokenPipeError, EOFError) as exc:
            code = self.proc.poll()
            raise WorkerError(
                self.name,
                f"died (exit code {code}) during {message.TYPE!r}: {exc}",
                self.stderr_tail(),
            ) from None
        except TimeoutError:
            raise WorkerError(
                self.name,
                f"no reply to {message.TYPE!r} within {timeout_s:g} s",
                self.stderr_tail(),
            ) from None
        if isinstance(reply, Error):
            raise WorkerError(self.name, reply.message, self.stderr_tail())
        if not isinstance(reply, reply_type):
            raise WorkerError(self.name, f"answered {reply.TYPE!r} to {message.TYPE!r}")
        return reply

    def init(self, problem: Problem) -> Ready:
        """Set the worker's solver up on ``problem``."""
        self.ready = self.request(Init(problem=problem), Ready, INIT_TIMEOUT_S)
        return self.ready

    def reset(self, q: np.ndarray) -> None:
        """Start the solver afresh from ``q`` [rad]."""
        self.request(Reset(q=np.asarray(q, float)), Done, REQUEST_TIMEOUT_S)

    def step(self, q: np.ndarray, targets: np.ndarray) -> StepResult:
        """One lock-step step from the measured ``q`` towards ``(n_tasks, 4, 4)`` targets."""
        return self.request(
            Step(q=np.asarray(q, float), targets=targets), StepResult, REQUEST_TIMEOUT_S
        )

    def block(self, q0: np.ndarray, targets: np.ndarray) -> BlockResult:
        """``len(targets)`` steps closed loop inside the worker, from ``q0``."""
        return self.request(
            Block(q0=np.asarray(q0, float), targets=targets), BlockResult, REQUEST_TIMEOUT_S
        )

    def close(self, timeout_s: float = 10.0) -> None:
        """Ask the worker to exit; kill it (this child only) if it has not within the timeout."""
        if self.proc.poll() is None:
            try:
                write_message(self.proc.stdin, Close())  # type: ignore[arg-type]
                self.proc.stdin.close()  # type: ignore[union-attr]
            except (BrokenPipeError, ValueError):
                pass  # already gone: nothing to ask
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._stderr.close()

    def __enter__(self) -> WorkerClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def start_worker(name: str, problem: Problem, log: bool = True) -> WorkerClient:
    """Start solver ``name``'s worker (building its venv first if needed) and set it up.

    Raises:
        KeyError: an unknown solver (the message lists the valid names).
        VenvUnavailableError: its venv could not be built.
        WorkerError: the worker failed to start or to set up the problem.
    """
    if name not in WORKERS:
        raise KeyError(f"unknown solver {name!r}; valid choices: {', '.join(WORKERS)}")
    spec = WORKERS[name]
    python = sys.executable if spec.venv is None else ensure_venv(spec.venv, log=log)
    client = WorkerClient(name, python, spec.module)
    try:
        client.init(problem)
    except WorkerError:
        client.close()
        raise
    return client


__all__ = ["WORKERS", "VenvUnavailableError", "WorkerClient", "WorkerError", "start_worker"]
