"""The README's command lines, run literally, in a fresh copy of the repository, default ports.

The copy holds exactly what git tracks (plus new files not ignored): no ``.venv``, no
``node_modules``. Its first ``./teleop`` makes its own environment, as on a new machine (pip's
download cache is the only thing shared with this machine). The environment handed to the
commands is scrubbed of this test run's virtual environment, so nothing leaks in.

- Quick start: ``./teleop up`` as written, stopped with SIGINT once ``joint_state`` shows the
  robot moved. ``./teleop test`` is not run recursively; CI runs it (``.ci/run``).
- Running across machines: every line as written (``<robot machine>`` is this machine), each its
  own process, until every service is up, the robot side publishes, and the preview answers.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from stackutil import all_services_alive, http_ok, observe, robot_moves

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
PREVIEW_URL = "http://127.0.0.1:8080"


def readme_commands(section: str) -> list[str]:
    """The command lines of the first ``bash`` block under heading ``section``, comments cut."""
    match = re.search(rf"^## {re.escape(section)}\n(.*?)(?=^## )", README, re.S | re.M)
    assert match, f"README has no section {section!r}"
    block = re.search(r"```bash\n(.*?)```", match.group(1), re.S)
    assert block, f"README section {section!r} has no bash block"
    lines = [re.split(r"\s+#", line)[0].strip() for line in block.group(1).splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


def _copy_of_repository(dest: Path) -> Path:
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.split(b"\0")
    for name in filter(None, (f.decode() for f in files)):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def _fresh_environment() -> dict[str, str]:
    """This process's environment without its virtual environment or the bootstrap's knobs."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env = {k: v for k, v in env.items() if not k.startswith("ASTRO_TELEOP_")}
    env.pop("PYTHON", None)
    venv_bin = str(Path(sys.executable).parent)
    env["PATH"] = os.pathsep.join(p for p in env["PATH"].split(os.pathsep) if p != venv_bin)
    return env


@pytest.fixture(scope="module")
def clone(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    yield _copy_of_repository(tmp_path_factory.mktemp("fresh") / "astro-teleop")


def _start(line: str, cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        ["bash", "-c", f"exec {line}"],
        cwd=cwd,
        env=_fresh_environment(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def test_readme_quick_start_is_up_and_test() -> None:
    assert readme_commands("Quick start") == ["./teleop up", "./teleop test"]
    assert "./teleop test" in (ROOT / ".ci" / "run").read_text(), "CI runs the README's tests"


def test_quick_start_up_as_written_moves_the_robot_and_stops_on_ctrl_c(clone: Path) -> None:
    (line,) = [c for c in readme_commands("Quick start") if c != "./teleop test"]
    t0 = time.monotonic()
    proc = _start(line, clone)
    try:
        with observe(DEFAULT_ENDPOINT) as obs:
            # The first run installs the environment: a generous bound, measured and printed.
            assert obs.wait(lambda: all_services_alive(obs), 400.0), obs.alive
            t_up = time.monotonic() - t0
            assert obs.wait(lambda: robot_moves(obs), 60.0), "the robot never moved"
            t_moving = time.monotonic() - t0
            assert obs.wait(lambda: http_ok(PREVIEW_URL), 30.0)
    finally:
        took_s, out = _stop(proc)
    print(f"\nfresh copy: services up after {t_up:.0f} s, robot moving after {t_moving:.0f} s")
    assert proc.returncode == 0, out
    assert took_s < 5.0, f"Ctrl-C took {took_s:.1f} s"
    lines = out.stdout.splitlines()
    services = sorted(re.findall(r"^astro-teleop up: (\w+) up$", out.stdout, re.M))
    assert services == ["bridge", "gateway", "ik", "preview"], lines
    assert len(lines) == 5 and PREVIEW_URL in lines[-1], lines
    # A quiet install: the bootstrap's pip run shows no warning of the project's packaging.
    noisy = [
        line
        for line in out.stderr.splitlines()
        if re.search(r"setuptools|BuildBackendWarning|^\s*!!", line)
    ]
    assert not noisy, "\n".join(noisy)


class _Output:
    def __init__(self, stdout: str, stderr: str) -> None:
        self.stdout, self.stderr = stdout, stderr

    def __str__(self) -> str:
        return f"stdout:\n{self.stdout[-3000:]}\nstderr:\n{self.stderr[-3000:]}"


def _stop(proc: subprocess.Popen[str]) -> tuple[float, _Output]:
    """SIGINT (Ctrl-C) the command; (seconds it took to exit, its output). Kills after 15 s."""
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    try:
        stdout, stderr = proc.communicate(timeout=15.0)
        took_s = time.monotonic() - t0
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        took_s = float("inf")
    return took_s, _Output(stdout, stderr)


def test_running_across_machines_as_written(clone: Path) -> None:
    lines = [
        c.replace("<robot machine>", "127.0.0.1")
        for c in readme_commands("Running across machines")
    ]
    assert [c.split()[1] for c in lines] == ["router", "bridge", "ik", "preview", "gateway"]
    procs = {}
    try:
        for line in lines:
            procs[line.split()[1]] = _start(line, clone)
        with observe(DEFAULT_ENDPOINT) as obs:
            assert obs.wait(lambda: all_services_alive(obs), 120.0), obs.alive
            assert obs.wait(lambda: len(obs.states) > 50, 30.0), "the bridge publishes nothing"
            assert obs.wait(lambda: http_ok(PREVIEW_URL), 30.0), "the preview does not answer"
            assert obs.wait(lambda: {"ik", "bridge"} <= obs.diagnostics.keys(), 10.0)
    finally:
        # Services first, the router they talk through last.
        results = {name: _stop(p) for name, p in reversed(procs.items())}
    for name, (took_s, out) in results.items():
        assert procs[name].returncode == 0, f"{name}\n{out}"
        assert took_s < 5.0, f"{name} took {took_s:.1f} s to stop"
