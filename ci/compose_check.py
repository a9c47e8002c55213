"""The stack checks of ``./teleop compose-test`` that need Zenoh and HTTP, run on the host.

``python ci/compose_check.py --router tcp/127.0.0.1:7447 --preview http://127.0.0.1:8080/``

Prints one ``ok``/``FAIL`` line per check and exits 1 if any failed:

- joint_state moves: some joint travels more than ``--min-range-rad`` while the bridge follows
  (the scripted operator drives the robot), within ``--timeout-s``;
- exactly one bridge publishes joint_state: one distinct ``header.source`` + ``run_id`` over the
  whole observation (at least ``--window-s``); a second bridge or a restarted one shows as two;
- the preview answers HTTP 200.

With ``--certs DIR`` the session is a mutual-TLS client with DIR's ``recorder`` certificate
(the stack of docker-compose.secure.yml).

The session is a Zenoh client of the router (it joins no peer mesh) and is always closed.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import zenoh

from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import JointState, MessageError, decode
from astro_teleop.common.pki import role_files
from astro_teleop.common.tls import ZenohTls
from astro_teleop.common.zenoh_session import ZenohConfig, open_session


class JointStates:
    """Every joint_state received (Zenoh callback thread), decoded with the project's codec."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.publishers: set[tuple[str, int]] = set()
        self.following: list[list[float]] = []
        self.names: list[str] = []
        self.count = 0
        self.count_following = 0
        self.invalid = 0

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), JointState)
        except MessageError:
            with self.lock:
                self.invalid += 1
            return
        with self.lock:
            self.count += 1
            self.publishers.add((msg.header.source, msg.header.run_id))
            self.names = msg.names
            if msg.mode == "following":
                self.count_following += 1
                self.following.append(msg.position_rad)
                del self.following[:-1000]

    def largest_travel(self) -> tuple[float, str]:
        """The largest range of one joint over the last following samples [rad], and its name."""
        with self.lock:
            if len(self.following) < 50:
                return 0.0, ""
            q = np.array(self.following)
            names = list(self.names)
        span = q.max(axis=0) - q.min(axis=0)
        i = int(np.argmax(span))
        return float(span[i]), names[i] if i < len(names) else str(i)


def report(ok: bool, what: str, detail: str) -> bool:
    print(f"[compose-test] {'ok  ' if ok else 'FAIL'} {what}: {detail}", flush=True)
    return ok


def check_joint_state(args: argparse.Namespace) -> bool:
    states = JointStates()
    keys = Keys(robot=args.robot_id)
    tls = ZenohTls()
    if args.certs:  # the secure stack: read it as the recorder role may
        files = role_files(Path(args.certs), "recorder")
        tls = ZenohTls(str(files.ca), str(files.cert), str(files.key))
    cfg = ZenohConfig(mode="client", connect=[args.router], tls=tls)
    t0 = time.monotonic()
    with open_session(cfg) as session:
        sub = session.declare_subscriber(keys.joint_state, states.on_sample)
        try:
            travel, joint = 0.0, ""
            while time.monotonic() - t0 < args.timeout_s:
                travel, joint = states.largest_travel()
                if travel > args.min_range_rad and time.monotonic() - t0 >= args.window_s:
                    break
                time.sleep(0.25)  # sleeping, not spinning: Zenoh's threads get the GIL
            took_s = time.monotonic() - t0
        finally:
            sub.undeclare()
    with states.lock:
        publishers, count, invalid = sorted(states.publishers), states.count, states.invalid
        following = states.count_following
    moved = f"{joint} travelled {travel:.3f} rad" if joint else "no joint moved"
    ok = report(
        travel > args.min_range_rad and invalid == 0,
        "joint_state moves",
        f"{moved} (> {args.min_range_rad}) in {took_s:.1f} s; {count / took_s:.0f} messages/s, "
        f"{following} of {count} while following, {invalid} invalid",
    )
    names = ", ".join(f"{src} run {run}" for src, run in publishers) or "none"
    return (
        report(
            len(publishers) == 1,
            "exactly one bridge publishes joint_state",
            f"{names} in {took_s:.1f} s",
        )
        and ok
    )


def check_preview(url: str, timeout_s: float) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as reply:
            status, size = reply.status, len(reply.read())
    except OSError as exc:
        return report(False, "preview answers HTTP 200", f"{url}: {exc}")
    return report(status == 200, "preview answers HTTP 200", f"{url}: HTTP {status}, {size} B")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--router", required=True, help="router endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--preview", required=True, help="preview URL, e.g. http://127.0.0.1:8080/")
    p.add_argument("--robot-id", default="astro")
    p.add_argument("--certs", help="certificates folder: connect over mutual TLS as 'recorder'")
    p.add_argument("--timeout-s", type=float, default=60.0, help="wait this long for motion [s]")
    p.add_argument("--window-s", type=float, default=3.0, help="observe at least this long [s]")
    p.add_argument("--min-range-rad", type=float, default=0.05)
    args = p.parse_args()
    try:
        ok = check_joint_state(args)
    except Exception as exc:  # no session to the router, ...: a failed check, said in one line
        ok = report(False, "joint_state", f"{type(exc).__name__}: {exc}")
    ok = check_preview(args.preview, 10.0) and ok
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
