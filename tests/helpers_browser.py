"""Start and stop a real headless Chromium on a URL (Debian's ``chromium``, software WebGL).

Usage::

    with HeadlessChromium("http://127.0.0.1:8080", width=800, height=600) as browser:
        ...  # the page is open until the block ends; then the process is killed

:func:`screenshot` runs a one-shot ``--screenshot`` instead.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path
from types import TracebackType

from astro_teleop.services.launcher import die_with_parent

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--mute-audio",
    "--hide-scrollbars",
)


def chromium_path() -> str | None:
    """The Chromium binary, or None when it is not installed."""
    return shutil.which("chromium") or (
        "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None
    )


class HeadlessChromium:
    """A headless Chromium process showing ``url``, with a fresh profile directory."""

    def __init__(self, url: str, width: int = 800, height: int = 600) -> None:
        binary = chromium_path()
        if binary is None:
            raise FileNotFoundError("chromium is not installed (apt-get install chromium)")
        self.url = url
        self._profile = tempfile.mkdtemp(prefix="astro-chromium-")
        self.log_path = Path(self._profile) / "chromium.log"
        self._log = open(self.log_path, "wb")  # noqa: SIM115 (closed in stop())
        self.proc = subprocess.Popen(
            [
                binary,
                *CHROMIUM_FLAGS,
                f"--user-data-dir={self._profile}",
                f"--window-size={width},{height}",
                url,
            ],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=die_with_parent,
        )

    def stop(self) -> None:
        """Kill the browser's process group and remove its profile."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
        self._log.close()
        shutil.rmtree(self._profile, ignore_errors=True)

    def log_tail(self, n_bytes: int = 2000) -> str:
        """The end of the browser's output (for failure messages)."""
        self._log.flush()
        return self.log_path.read_bytes()[-n_bytes:].decode(errors="replace")

    def __enter__(self) -> HeadlessChromium:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def screenshot(
    url: str, out_png: Path, width: int = 1000, height: int = 700, wait_ms: int = 8000
) -> None:
    """One ``chromium --screenshot`` of ``url`` after ``wait_ms`` of virtual time."""
    binary = chromium_path()
    if binary is None:
        raise FileNotFoundError("chromium is not installed (apt-get install chromium)")
    with tempfile.TemporaryDirectory(prefix="astro-chromium-") as profile:
        subprocess.run(
            [
                binary,
                *CHROMIUM_FLAGS,
                f"--user-data-dir={profile}",
                f"--window-size={width},{height}",
                f"--screenshot={out_png}",
                f"--virtual-time-budget={wait_ms}",
                url,
            ],
            check=True,
            capture_output=True,
            timeout=120 + wait_ms / 1000,
        )
