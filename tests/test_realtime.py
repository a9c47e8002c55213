"""The real-time measures: each applied or refused with its reason, and bad values named."""

from __future__ import annotations

import gc
import os

import pytest

from astro_teleop.common.config import ConfigError
from astro_teleop.common.realtime import RealtimeConfig, apply_realtime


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
