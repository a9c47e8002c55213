"""The real-time measures: each applied or refused with its reason, and bad values named."""

from __future__ import annotations

import gc
import os
import resource
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from netutil import loopback_router

from astro_teleop.common.config import ConfigError
from astro_teleop.common.keys import Keys
from astro_teleop.common.realtime import RealtimeConfig, apply_realtime
from astro_teleop.services.launcher import die_with_parent
from astro_teleop.services.robot_bridge.camera import _lower_priority


def test_a_cpu_that_is_not_there_and_a_bad_priority_are_named() -> None:
    cpus = sorted(os.sched_getaffinity(0))
    with pytest.raises(ConfigError, match=r"cpu_affinity\[0\].*valid choices: " + str(cpus[0])):
        RealtimeConfig(cpu_affinity=[max(cpus) + 64])
    with pytest.raises(ConfigError, match="fifo_priority"):
        RealtimeConfig(fifo_priority=100)


def test_every_measure_is_applied_or_refused_with_its_reason() -> None:
    cpus = os.sched_getaffinity(0)
    policy = os.sched_getscheduler(0)
    try:
        out = apply_realtime(
            RealtimeConfig(cpu_affinity=[min(cpus)], fifo_priority=10, gc_freeze=True), "test"
        )
        assert out["cpu_affinity"] == f"on: CPUs [{min(cpus)}]"
        assert os.sched_getaffinity(0) == {min(cpus)}
        if out["sched_fifo"].startswith("on"):
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
        else:  # an unprivileged process: the reason and the way out
            assert "refused" in out["sched_fifo"] and "CAP_SYS_NICE" in out["sched_fifo"]
            assert os.geteuid() != 0
        assert out["gc_freeze"].startswith("on") and gc.get_freeze_count() > 0
    finally:
        os.sched_setaffinity(0, cpus)
        os.sched_setscheduler(0, policy, os.sched_param(0))
        gc.unfreeze()


def test_nothing_is_applied_by_default_but_the_frozen_start_up() -> None:
    out = apply_realtime(RealtimeConfig(), "test")
    gc.unfreeze()
    assert out["cpu_affinity"] == "off" and out["sched_fifo"] == "off"
    assert out["gc_freeze"].startswith("on")


def _fifo_permitted() -> bool:
    try:
        return os.sched_get_priority_max(os.SCHED_FIFO) > 0 and (
            os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] > 0
        )
    except (AttributeError, OSError):
        return False


def _policies(pid: int) -> dict[str, int]:
    """Thread name (with its id) -> scheduling policy of every thread of process ``pid``."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            out[f"{name}/{tid}"] = os.sched_getscheduler(int(tid))
        except (FileNotFoundError, ProcessLookupError):
            continue  # the thread ended meanwhile
    return out


@pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO is not permitted here")
def test_a_service_with_a_fifo_priority_runs_its_zenoh_threads_under_fifo(tmp_path: Path) -> None:
    """The threads that receive and decode a loop's inputs are Zenoh's: they get the loop's
    scheduling, because the service applies it before its session opens."""
    cfg = tmp_path / "gateway.toml"
    cfg.write_text("[realtime]\nfifo_priority = 10\n")
    with loopback_router() as (router, endpoint):
        got = threading.Event()
        sub = router.declare_subscriber(Keys().trackers, lambda _s: got.set())
        cmd = [sys.executable, "-m", "astro_teleop.services.cli", "gateway", "--config", str(cfg)]
        proc = subprocess.Popen(
            [*cmd, "--mode", "peer", "--connect", endpoint, "--listen", "tcp/127.0.0.1:0"],
            preexec_fn=die_with_parent,
        )
        try:
            assert got.wait(60.0), "the gateway published no tracker frame"
            policies = _policies(proc.pid)
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(20.0)
            sub.undeclare()
    # The main thread applied it, and every thread made after it inherits it: Zenoh's (named
    # rx-0, tx-0, net-0, ...) and any later one. Only threads the imports made before (numpy's
    # BLAS worker) keep normal scheduling.
    tid = {name: int(name.rsplit("/", 1)[1]) for name in policies}
    zenoh_threads = [n for n in policies if n.split("-")[0] in ("rx", "tx", "net", "acc", "app")]
    assert len(zenoh_threads) >= 3, sorted(policies)
    first = min(tid[n] for n in zenoh_threads)
    late_normal = [
        n for n, policy in policies.items() if policy != os.SCHED_FIFO and tid[n] >= first
    ]
    assert policies[f"python/{proc.pid}"] == os.SCHED_FIFO
    assert not late_normal, f"not SCHED_FIFO: {late_normal} of {sorted(policies)}"


@pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO is not permitted here")
def test_the_camera_thread_leaves_fifo_scheduling_for_a_lower_priority() -> None:
    seen: dict[str, int] = {}

    def camera_thread() -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))  # as inherited
        tid = threading.get_native_id()
        nice = os.getpriority(os.PRIO_PROCESS, tid)
        _lower_priority(5)
        seen["policy"] = os.sched_getscheduler(0)
        seen["nice"] = os.getpriority(os.PRIO_PROCESS, tid) - nice

    t = threading.Thread(target=camera_thread)
    t.start()
    t.join()
    assert seen == {"policy": os.SCHED_OTHER, "nice": 5}
