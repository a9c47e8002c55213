"""Helpers to run and observe whole stacks of service processes over loopback Zenoh."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from dataclasses import dataclass, field

import numpy as np
from netutil import peer_config

from astro_teleop.common.keys import SERVICES, Keys
from astro_teleop.common.messages import (
    Diagnostics,
    DropCounter,
    IkPreview,
    JointState,
    TrackerFrame,
)
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.zenoh_session import ZenohConfig, open_session

CLI = [sys.executable, "-m", "astro_teleop.services.cli"]


def spawn(args: list[str], **kw: object) -> subprocess.Popen[str]:
    """Start a process in its own session (so SIGINT reaches only it), output captured."""
    return subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        **kw,
    )  # type: ignore[call-overload]


def read_until(proc: subprocess.Popen[str], text: str) -> str:
    """Read the process's output line by line up to the first line holding ``text``; returns
    it. Fails with all it read if the process ends first."""
    seen = []
    for line in proc.stdout:  # type: ignore[union-attr]
        seen.append(line)
        if text in line:
            return line
    raise AssertionError(f"no line with {text!r}; the process said:\n{''.join(seen)[-3000:]}")


def interrupt_and_wait(proc: subprocess.Popen[str], timeout_s: float) -> tuple[float, str]:
    """SIGINT the process group; return (seconds it took to exit, its output). Kills on timeout."""
    t0 = time.monotonic()
    with contextlib.suppress(ProcessLookupError):  # already ended, its group gone
        os.killpg(proc.pid, signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        return float("inf"), out
    return time.monotonic() - t0, out or ""


@dataclass
class Observer:
    """Subscribes to everything a stack publishes; call inside ``with observe(...)``."""

    keys: Keys
    drops: DropCounter = field(default_factory=DropCounter)
    states: list[JointState] = field(default_factory=list)
    alive: set[str] = field(default_factory=set)
    diagnostics: dict[str, Diagnostics] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.joint_state: Inbox[JointState] = Inbox(
            JointState, self.drops, on_message=self._on_state
        )
        self.preview: Inbox[IkPreview] = Inbox(IkPreview, self.drops)
        self.trackers: Inbox[TrackerFrame] = Inbox(TrackerFrame, self.drops)
        self.diag: Inbox[Diagnostics] = Inbox(Diagnostics, self.drops, on_message=self._on_diag)

    def _on_state(self, rec) -> None:
        with self.lock:
            self.states.append(rec.msg)

    def _on_diag(self, rec) -> None:
        with self.lock:
            self.diagnostics[rec.msg.service] = rec.msg

    def positions(self) -> np.ndarray:
        with self.lock:
            return np.array([s.position_rad for s in self.states])

    def wait(self, pred, timeout_s: float) -> bool:
        ev = threading.Event()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred():
                return True
            ev.wait(0.05)
        return bool(pred())


class observe:  # noqa: N801 (context manager used like a function)
    """``with observe(endpoint, robot) as obs:`` a session subscribed to the stack (a peer of
    ``endpoint``'s router, or as ``config`` says)."""

    def __init__(
        self, endpoint: str, robot: str = "astro", config: ZenohConfig | None = None
    ) -> None:
        self.endpoint = endpoint
        self.obs = Observer(Keys(robot=robot))
        self.config = config or peer_config(endpoint)

    def __enter__(self) -> Observer:
        k = self.obs.keys
        self._cm = open_session(self.config)
        s = self._cm.__enter__()
        self._subs = [
            s.declare_subscriber(k.joint_state, self.obs.joint_state.on_sample),
            s.declare_subscriber(k.ik_preview, self.obs.preview.on_sample),
            s.declare_subscriber(k.trackers, self.obs.trackers.on_sample),
            s.declare_subscriber(k.all_diagnostics, self.obs.diag.on_sample),
        ]

        def on_alive(sample) -> None:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            with self.obs.lock:
                if str(sample.kind).endswith("PUT"):
                    self.obs.alive.add(name)
                else:
                    self.obs.alive.discard(name)

        self._subs.append(s.liveliness().declare_subscriber(k.all_alive, on_alive, history=True))
        return self.obs

    def __exit__(self, *exc: object) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._cm.__exit__(*exc)


def all_services_alive(obs: Observer) -> bool:
    with obs.lock:
        return set(SERVICES) <= obs.alive


def robot_moves(obs: Observer, min_range_rad: float = 0.05) -> bool:
    """Some joint travelled more than ``min_range_rad`` while the bridge was following."""
    with obs.lock:
        follow = [s.position_rad for s in obs.states if s.mode == "following"]
    if len(follow) < 50:
        return False
    q = np.array(follow[-500:])
    return float(np.max(q.max(axis=0) - q.min(axis=0))) > min_range_rad


def http_ok(url: str) -> bool:
    """The URL answers HTTP 200 (within 2 s)."""
    try:
        with urllib.request.urlopen(url, timeout=2) as resp:
            return resp.status == 200
    except OSError:
        return False
