"""Mutual TLS and access control on real services: who may write what, proven on joint_state.

A router (``astro-teleop router --certs``), the bridge and the IK server run as processes, each
a client over ``tls/`` with its role's certificate. This test is the operator (the ``operator``
certificate) and every attacker. What the robot does is read from the bridge's real
``joint_state``; that the router, not a service, refused a message is read from the services'
diagnostics (their rejection counters do not move: the message never reached them).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import subprocess
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import zenoh
from frames import operator_frame
from netutil import free_port
from stackutil import CLI, interrupt_and_wait, read_until, spawn

from astro_teleop.common import pki
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import (
    Diagnostics,
    DropCounter,
    Header,
    JointCommand,
    JointState,
    TrackerFrame,
    encode,
    now_ns,
)
from astro_teleop.common.node import ServiceNode
from astro_teleop.common.runtime import Inbox
from astro_teleop.common.startup import StartupError
from astro_teleop.common.tls import ZenohTls
from astro_teleop.common.zenoh_session import ZenohConfig, open_session

MOVED_RAD = 1e-3  # more than this on any joint: the robot moved
KEYS = Keys()


def _tls(files: pki.RoleFiles) -> ZenohTls:
    return ZenohTls(str(files.ca), str(files.cert), str(files.key))


def _client(endpoint: str, files: pki.RoleFiles) -> ZenohConfig:
    return ZenohConfig(mode="client", connect=[endpoint], tls=_tls(files))


def _raw_client(endpoint: str, tls: dict[str, object]) -> zenoh.Config:
    """A Zenoh client config written by hand (no checks of ours in the way)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/timeout_ms", "1500")
    if tls:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    return conf


def _raw_tls(files: pki.RoleFiles) -> dict[str, object]:
    return {
        "root_ca_certificate": str(files.ca),
        "enable_mtls": True,
        "connect_certificate": str(files.cert),
        "connect_private_key": str(files.key),
    }


@dataclass
class Robot:
    """The robot as the bridge reports it, and every service's diagnostics."""

    states: list[JointState] = field(default_factory=list)
    diags: dict[str, Diagnostics] = field(default_factory=dict)
    changed: threading.Condition = field(default_factory=threading.Condition)

    def on_state(self, rec) -> None:  # type: ignore[no-untyped-def]
        with self.changed:
            self.states.append(rec.msg)
            self.changed.notify_all()

    def on_diag(self, rec) -> None:  # type: ignore[no-untyped-def]
        with self.changed:
            self.diags[rec.msg.service] = rec.msg
            self.changed.notify_all()

    def wait(self, pred, timeout_s: float = 30.0) -> bool:  # type: ignore[no-untyped-def]
        with self.changed:
            return bool(self.changed.wait_for(pred, timeout_s))

    def q(self) -> np.ndarray:
        with self.changed:
            return np.array(self.states[-1].position_rad)

    def fresh_diag(self, service: str) -> Diagnostics:
        with self.changed:
            before = self.diags.get(service)
        assert self.wait(lambda: self.diags.get(service) is not before, 10.0)
        with self.changed:
            return self.diags[service]


@dataclass
class SecureStack:
    endpoint: str
    certs: Path
    spare: Path  # the same CA's certificates, issued after the router started
    revoked: pki.RoleFiles
    session: zenoh.Session  # this test's operator session
    robot: Robot
    procs: dict[str, subprocess.Popen[str]]
    run_id: int = 7
    seq: int = 0

    def operator_frame(self, dx_m: float) -> TrackerFrame:
        """The operator's frame: every tracker at a fixed pose, the right hand moved ``dx_m``."""
        self.seq += 1
        positions = {n: (0.3, 0.0, 1.0) for n in ("head", "left", "right", "waist")}
        positions["right"] = (0.3 + dx_m, 0.0, 1.0)
        return operator_frame(self.seq, self.run_id, positions, controllers=True)

    def for_1s(self, send) -> float:  # type: ignore[no-untyped-def]
        """Run ``send(i)`` at ~100 Hz for 1 s; how far any joint moved meanwhile [rad]."""
        q0 = self.robot.q()
        tick = threading.Event()
        for i in range(100):
            send(i)
            tick.wait(0.01)
        tick.wait(0.3)  # anything accepted would have acted by now
        with self.robot.changed:
            q = np.array([s.position_rad for s in self.robot.states[-300:]])
        return float(np.max(np.abs(q - q0)))


def _start(args: list[str]) -> subprocess.Popen[str]:
    return spawn([*CLI, *args, "--log-level", "WARNING"])


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureStack]:
    tmp = Path(tmp_path_factory.mktemp("secure"))
    certs = tmp / "certs"
    # An operator certificate revoked before the router starts: its files are kept aside.
    first = pki.issue_role_cert(certs, "operator")
    revoked_dir = tmp / "revoked"
    revoked_dir.mkdir()
    revoked = pki.RoleFiles(
        ca=Path(shutil.copy(first.ca, revoked_dir)),
        cert=Path(shutil.copy(first.cert, revoked_dir)),
        key=Path(shutil.copy(first.key, revoked_dir)),
    )
    pki.revoke(certs, pki.certificate_common_name(first.cert))
    pki.ensure_zenoh_certs(certs, pki.ROLES)
    spare = tmp / "spare"
    shutil.copytree(certs, spare)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    secure = ["--certs", str(certs), "--connect", endpoint]
    procs = {"router": _start(["router", "--certs", str(certs), "--listen", endpoint])}
    robot = Robot()
    try:
        # Clients fail at once when no router answers: start them once it listens.
        read_until(procs["router"], "router listening on tls/")
        procs["bridge"] = _start(["bridge", *secure])
        procs["ik"] = _start(["ik", *secure])
        operator = pki.role_files(certs, "operator")
        # The robot is watched from its own session (a session delivers its own puts locally).
        watcher = pki.role_files(certs, "recorder")
        with (
            open_session(_client(endpoint, operator)) as session,
            open_session(_client(endpoint, watcher)) as watch,
        ):
            states = Inbox(JointState, DropCounter(), on_message=robot.on_state)
            diags = Inbox(Diagnostics, DropCounter(), on_message=robot.on_diag)
            subs = [
                watch.declare_subscriber(KEYS.joint_state, states.on_sample),
                watch.declare_subscriber(KEYS.all_diagnostics, diags.on_sample),
            ]
            ready = robot.wait(lambda: robot.states and {"ik", "bridge"} <= robot.diags.keys(), 60)
            if not ready:
                outs = {n: interrupt_and_wait(p, 5.0)[1][-800:] for n, p in procs.items()}
                pytest.fail(f"the secure stack did not come up: {outs}")
            yield SecureStack(endpoint, certs, spare, revoked, session, robot, procs)
            for s in subs:
                s.undeclare()
    finally:
        for p in procs.values():
            interrupt_and_wait(p, 5.0)


def test_the_operator_certificate_drives_the_arm_through_trackers(stack: SecureStack) -> None:
    put = stack.session.put
    stack.for_1s(lambda i: put(KEYS.trackers, encode(stack.operator_frame(0.0))))  # engage
    moved = stack.for_1s(lambda i: put(KEYS.trackers, encode(stack.operator_frame(0.001 * i))))
    assert moved > 0.02, f"the operator's trackers moved the arm by only {moved:.4f} rad"
    assert stack.robot.fresh_diag("ik").leases["trackers"].startswith("gateway/0 run 7")


def _names_and_q(stack: SecureStack) -> tuple[list[str], np.ndarray]:
    with stack.robot.changed:
        last = stack.robot.states[-1]
    q = np.array(last.position_rad)
    q[list(last.names).index("right_elbow")] += 0.3
    return list(last.names), q


def _forged_command(names: list[str], q: np.ndarray, seq: int, run_id: int) -> bytes:
    """A JointCommand claiming the IK's source, stamped now, encoded."""
    t = now_ns()
    msg = JointCommand(Header(seq, t, t, "ik/0", run_id), names, q.tolist(), [0.0] * len(q))
    return encode(msg)


def test_the_operator_certificate_cannot_command_the_joints(stack: SecureStack) -> None:
    names, q = _names_and_q(stack)
    before = stack.robot.fresh_diag("bridge").counters
    moved = stack.for_1s(
        lambda i: stack.session.put(KEYS.joint_command, _forged_command(names, q, i + 1, 99))
    )
    assert moved < MOVED_RAD, f"an operator's JointCommand moved the robot by {moved:.4f} rad"
    _assert_none_reached_the_bridge(stack, before)


def _assert_none_reached_the_bridge(stack: SecureStack, before: dict[str, int]) -> None:
    after = stack.robot.fresh_diag("bridge").counters
    changed = {k: after[k] - before.get(k, 0) for k in after if after[k] != before.get(k, 0)}
    # The bridge's own refusals of a foreign command; under load the legit IK's late commands
    # also count (command_stale, command_rejected_too_old): they are not the attacker's.
    refusals = ("dropped", "rejected", "command_not_commander", "second_publisher")
    assert not [k for k in changed if k.startswith(refusals)], (
        f"the commands reached the bridge (refused there, not at the router): {changed}"
    )


def test_the_operator_certificate_cannot_fake_the_robot_state(stack: SecureStack) -> None:
    names, q = _names_and_q(stack)
    before = stack.robot.fresh_diag("ik").counters

    def state(i: int) -> None:
        t = now_ns()
        msg = JointState(Header(i + 1, t, t, "bridge/0", 99), names, q.tolist(), [0.0] * len(q))
        stack.session.put(KEYS.joint_state, encode(msg))

    stack.for_1s(state)
    after = stack.robot.fresh_diag("ik").counters
    assert after.get("dropped_not_holder", 0) == before.get("dropped_not_holder", 0)
    assert after.get("second_publisher_joint_state", 0) == 0
    with stack.robot.changed:
        fake = [s for s in stack.robot.states if s.header.run_id == 99]
    assert not fake, "a JointState put by the operator reached a subscriber"


def test_the_preview_certificate_cannot_put_trackers(stack: SecureStack) -> None:
    preview = pki.role_files(stack.certs, "preview")
    with open_session(_client(stack.endpoint, preview)) as session:
        stack.run_id = 8
        moved = stack.for_1s(
            lambda i: session.put(KEYS.trackers, encode(stack.operator_frame(0.05 * (i % 2))))
        )
    assert moved < MOVED_RAD, f"a preview's trackers moved the robot by {moved:.4f} rad"
    assert "run 8" not in stack.robot.fresh_diag("ik").leases["trackers"]


def test_no_service_listens_anywhere_and_a_peer_gets_no_path_around_the_router(
    stack: SecureStack,
) -> None:
    for name in ("bridge", "ik"):
        assert _listening_ports(stack.procs[name].pid) == set(), f"{name} listens"
    # A peer (not a client) with the operator's certificate reaches only the router.
    conf = _raw_client(stack.endpoint, _raw_tls(pki.role_files(stack.certs, "operator")))
    conf.insert_json5("mode", '"peer"')
    names, q = _names_and_q(stack)
    before = stack.robot.fresh_diag("bridge").counters
    with zenoh.open(conf) as peer:
        moved = stack.for_1s(
            lambda i: peer.put(KEYS.joint_command, _forged_command(names, q, i + 1, 98))
        )
    assert moved < MOVED_RAD, f"a peer's JointCommand moved the robot by {moved:.4f} rad"
    _assert_none_reached_the_bridge(stack, before)


def _listening_ports(pid: int) -> set[int]:
    """TCP ports a process listens on (its socket inodes matched in /proc/net/tcp{,6})."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        target = os.readlink(fd)
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[3] == "0A" and cols[9] in inodes:  # state LISTEN
                ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


def test_plain_tcp_and_a_client_without_certificate_cannot_open(stack: SecureStack) -> None:
    plain = stack.endpoint.replace("tls/", "tcp/")
    with pytest.raises(zenoh.ZError):
        zenoh.open(_raw_client(plain, {})).close()
    ca_only = {"root_ca_certificate": str(pki.role_files(stack.certs, "ik").ca)}
    with pytest.raises(zenoh.ZError):
        zenoh.open(_raw_client(stack.endpoint, ca_only)).close()


def test_an_expired_certificate_is_refused_and_named(stack: SecureStack) -> None:
    past = dt.datetime.now(dt.UTC) - dt.timedelta(days=3)
    files = pki.issue_role_cert(
        stack.spare, "operator", not_before=past, not_after=past + dt.timedelta(days=1)
    )
    with pytest.raises(StartupError, match=r"expired on \d{4}-\d\d-\d\d"):
        open_session(_client(stack.endpoint, files))
    with pytest.raises(zenoh.ZError):  # the router refuses it too, not only our check
        zenoh.open(_raw_client(stack.endpoint, _raw_tls(files))).close()


def test_a_certificate_of_another_ca_is_refused_and_named(
    stack: SecureStack, tmp_path: Path
) -> None:
    files = pki.ensure_zenoh_certs(tmp_path / "other", ["operator"])["operator"]
    ours = pki.role_files(stack.certs, "operator").ca
    mixed = pki.RoleFiles(ca=ours, cert=files.cert, key=files.key)
    with pytest.raises(StartupError, match="not issued by the CA"):
        open_session(_client(stack.endpoint, mixed))
    with pytest.raises(zenoh.ZError):
        zenoh.open(_raw_client(stack.endpoint, _raw_tls(mixed))).close()


def test_a_revoked_or_unknown_common_name_is_refused_with_the_reason(stack: SecureStack) -> None:
    unknown = pki.issue_role_cert(stack.spare, "operator")  # same CA, after the router started
    for files in (stack.revoked, unknown):
        with open_session(_client(stack.endpoint, files)) as session:
            with pytest.raises(StartupError, match="grants it nothing as role 'operator'"):
                ServiceNode(session, KEYS, "gateway", 2.0, tls=_tls(files))
            stack.run_id += 1
            moved = stack.for_1s(
                lambda i: session.put(KEYS.trackers, encode(stack.operator_frame(0.05 * (i % 2))))
            )
            assert moved < MOVED_RAD, f"a refused certificate moved the robot by {moved:.4f} rad"
    # The same, as a user sees it: the gateway with that certificate stops with one line.
    folder = stack.spare / "as-revoked"
    (folder / "zenoh").mkdir(parents=True)
    shutil.copy(stack.revoked.ca, folder / "ca.pem")
    shutil.copy(stack.revoked.cert, folder / "zenoh" / "operator.pem")
    shutil.copy(stack.revoked.key, folder / "zenoh" / "operator-key.pem")
    out = subprocess.run(
        [*CLI, "gateway", "--certs", str(folder), "--connect", stack.endpoint],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1, out.stderr[-2000:]
    assert "grants it nothing as role 'operator'" in out.stderr, out.stderr[-2000:]
