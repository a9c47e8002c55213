"""Private virtual environments for the IK references, built on demand from PyPI.

Each reference (placo, mink) pins its own pinocchio, coal or MuJoCo, which must not meet the
project's, so each runs in its own venv: ``~/.cache/astro-teleop/bench-venvs/<name>-<hash>``,
``<hash>`` over the pinned requirements and the interpreter's version, made with
``python -m venv`` and ``pip install`` of the pinned versions, then stamped. A stamped venv is
reused as it is; a build that fails leaves no stamp and raises :class:`VenvUnavailableError` with
pip's last lines (no network, no wheel for this platform), which the benchmark prints as the
reason it skips that reference.

Run:  python benchmarks/ik_refs/venvs.py [placo mink]   (build or check, print the paths)
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

CACHE_DIR = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "astro-teleop"
VENVS_DIR = CACHE_DIR / "bench-venvs"
_STAMP = ".astro-teleop-bench-ok"
PIP_TIMEOUT_S = 900.0
"""Longest a ``pip install`` of one venv may take [s] before the reference is skipped."""


class VenvUnavailableError(RuntimeError):
    """A reference's venv could not be built: ``name`` and the reason (pip's last lines)."""

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"venv {name!r} unavailable: {reason}")
        self.name = name
        self.reason = reason


@dataclass(frozen=True)
class VenvSpec:
    """One reference's environment: what to install and how to check it."""

    name: str
    """Reference name (``placo``, ``mink``): the venv folder's prefix."""
    requirements: tuple[str, ...]
    """Pinned requirements (``pkg==version``) installed from PyPI."""
    check_imports: tuple[str, ...]
    """Modules that must import in the venv for it to be stamped."""

    @property
    def key(self) -> str:
        """12 hex digits over the requirements and the interpreter's major.minor."""
        text = "\n".join([f"{sys.version_info[0]}.{sys.version_info[1]}", *self.requirements])
        return hashlib.sha1(text.encode()).hexdigest()[:12]

    @property
    def path(self) -> Path:
        """Folder of this venv."""
        return VENVS_DIR / f"{self.name}-{self.key}"

    @property
    def python(self) -> Path:
        """The venv's interpreter."""
        return self.path / "bin" / "python"


SPECS: dict[str, VenvSpec] = {
    spec.name: spec
    for spec in (
        VenvSpec(
            "placo",
            # placo 0.10.2's wheel pins its own pin (pinocchio 3.8) and, through it, coal.
            ("placo==0.10.2", "pin==3.8.0", "coal==3.0.2", "numpy==2.3.5", "msgpack==1.2.4"),
            ("placo", "msgpack", "numpy"),
        ),
        VenvSpec(
            "mink",
            # mink 1.3.0 on MuJoCo, its QPs through qpsolvers with daqp.
            (
                "mink==1.3.0",
                "mujoco==4.1.0",
                "qpsolvers[daqp]==4.13.0",
                "daqp==0.11.0",
                "numpy==2.4.6",
                "msgpack==1.2.4",
            ),
            ("mink", "mujoco", "daqp", "msgpack", "numpy"),
        ),
    )
}
"""The references that need their own venv, by name."""


def _tail(text: str, lines: int = 4) -> str:
    """The last ``lines`` lines of pip's output that are not warnings, joined."""
    kept = [
        line.strip()
        for line in text.strip().splitlines()
        if line.strip() and not line.lstrip().startswith("WARNING")
    ]
    return " | ".join(kept[-lines:])


def _run(cmd: list[str], name: str, timeout_s: float) -> None:
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL
        )
    except subprocess.TimeoutExpired:
        raise VenvUnavailableError(
            name, f"{' '.join(cmd[:4])} ... timed out after {timeout_s:g} s"
        ) from None
    except OSError as exc:
        raise VenvUnavailableError(name, f"{cmd[0]}: {exc}") from None
    if proc.returncode != 0:
        raise VenvUnavailableError(
            name, f"{' '.join(cmd[:4])} ... exited {proc.returncode}: {_tail(proc.stderr)}"
        )


def ensure_venv(name: str, log: bool = True) -> Path:
    """The interpreter of reference ``name``'s venv, built first if it has no stamp.

    Several benchmarks started at once build it once (a file lock beside it).

    Raises:
        KeyError: ``name`` is not in :data:`SPECS` (the message lists the valid names).
        VenvUnavailableError: venv creation, pip or the import check failed.
    """
    if name not in SPECS:
        raise KeyError(f"no venv spec {name!r}; valid choices: {', '.join(sorted(SPECS))}")
    spec = SPECS[name]
    stamp = spec.path / _STAMP
    if stamp.is_file() and spec.python.is_file():
        return spec.python
    VENVS_DIR.mkdir(parents=True, exist_ok=True)
    with open(VENVS_DIR / f"{spec.path.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if stamp.is_file() and spec.python.is_file():
            return spec.python
        if log:
            print(f"[bench] building the {name} venv {spec.path} ({', '.join(spec.requirements)})")
        _run([sys.executable, "-m", "venv", "--clear", str(spec.path)], name, 120.0)
        pip = [str(spec.python), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
        _run([*pip, *spec.requirements], name, PIP_TIMEOUT_S)
        check = "; ".join(f"import {module}" for module in spec.check_imports)
        _run([str(spec.python), "-c", check], name, 120.0)
        stamp.write_text("\n".join(spec.requirements) + "\n")
    return spec.python


def main() -> None:
    names = sys.argv[1:] or sorted(SPECS)
    for name in names:
        try:
            print(f"{name}: {ensure_venv(name)}")
        except VenvUnavailableError as exc:
            print(f"{name}: skipped: {exc.reason}")


if __name__ == "__main__":
    main()
