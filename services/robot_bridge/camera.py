"""The bridge's camera thread: capture from the driver, stamp, encode, publish ``CameraFrame``.

Per frame, at ``[camera] rate_hz`` on its own thread (the control loop never waits for it)::

    driver.capture(name, width_px, height_px)  -> RGB pixels + capture stamp
        -> resized to width_px x height_px if the camera gave another size
        -> capture time (ms mod 2^32) drawn in the top-left corner (common/frame_stamp.py)
        -> JPEG (Pillow, jpeg_quality) -> CameraFrame on camera/<name>

Both header stamps are the capture time (see :class:`~astro_teleop.common.messages.
CameraFrame`). Stage latencies, in the bridge's diagnostics: ``camera_capture`` (the driver's
capture call: the simulator's rendering), ``camera_encode`` (stamp and JPEG) and
``camera_capture->sent`` (capture stamp to the put). With ``only_when_subscribed`` nothing is
captured while no subscriber matches the key (``camera_idle_no_subscriber`` counts those
slots).

The thread holds the GIL only in short pieces (a pipe read, numpy copies, one Zenoh put; the
JPEG encoder releases it; the simulator renders in a process of its own), the bridge's switch
interval (0.5 ms) hands it back to the control loop quickly, and the thread runs at a lower
CPU priority (nice +10) than the loop: ``benchmarks/bench_camera.py`` measures the loop with
and without it.
"""

from __future__ import annotations

import io
import logging
import os
import sys
import threading
import time

import numpy as np
from PIL import Image

from astro_teleop.common import frame_stamp
from astro_teleop.common.messages import CameraFrame, Header, SequenceCounter, now_ns
from astro_teleop.common.runtime import LatencyStats, Publisher, RateLoop, RateMeter
from astro_teleop.services.robot_bridge.config import CameraConfig
from astro_teleop.services.robot_bridge.drivers import DriverError, RobotDriver

log = logging.getLogger("astro_teleop.bridge.camera")

CAMERA_THREAD_NICENESS = 10
"""Added to the camera thread's own nice value (Linux: per thread), as the simulator's render
process is: on a busy robot computer the control loop thread gets the CPU first."""
ERROR_LOG_PERIOD_S = 5.0
"""Capture errors are logged at most this often [s] (all are counted)."""


def _lower_priority(niceness: int) -> None:
    """Raise this thread's nice value by ``niceness`` (never needs a privilege; Linux threads
    have their own; elsewhere it is the process's, so it is skipped). A thread created in a
    ``SCHED_FIFO`` process (``[realtime] fifo_priority``) inherits it, which nice does not
    touch: it first goes back to normal scheduling."""
    if not sys.platform.startswith("linux"):
        return
    tid = threading.get_native_id()
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(
            os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + niceness)
        )
    except OSError as exc:
        log.info("camera thread keeps its priority: %s", exc)


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """Baseline JPEG of ``(H, W, 3)`` uint8 pixels (4:2:0 chroma subsampling) [bytes]."""
    buf = io.BytesIO()
    Image.fromarray(rgb, "RGB").save(buf, "JPEG", quality=quality)
    return buf.getvalue()


class CameraStream:
    """Captures one driver camera and publishes it; ``start()``, then ``join()`` after
    ``stop`` is set.

    Args:
        config: the ``[camera]`` table.
        driver: a connected driver that has camera ``config.name``.
        publisher: the publisher on ``camera/<name>``.
        source: this bridge's ``<service>/<instance>`` (the headers' source).
        stop: set to end the thread.
        latency: where the camera stages go (the bridge's, thread-safe).
    """

    def __init__(
        self,
        config: CameraConfig,
        driver: RobotDriver,
        publisher: Publisher,
        source: str,
        stop: threading.Event,
        latency: LatencyStats,
    ) -> None:
        self.config = config
        self.driver = driver
        self.publisher = publisher
        self.seq = SequenceCounter(source)
        self.stop = stop
        self.latency = latency
        self.rate = RateMeter(window=100)
        self.counters: dict[str, int] = {
            "camera_frames": 0,
            "camera_errors": 0,
            "camera_overruns": 0,
            "camera_idle_no_subscriber": 0,
            "camera_resized": 0,
        }
        self.last_size_bytes = 0
        self._last_error_log_s = -float("inf")
        self._thread = threading.Thread(target=self._run, name="bridge-camera", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout_s: float = 5.0) -> None:
        if self._thread.is_alive():
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("camera thread did not stop within %.0f s", timeout_s)

    def values(self) -> dict[str, float]:
        """Readings for the bridge's diagnostics."""
        return {
            "camera_rate_hz": self.rate.hz,
            "camera_frame_kb": self.last_size_bytes / 1000.0,
        }

    def _run(self) -> None:
        _lower_priority(CAMERA_THREAD_NICENESS)
        loop = RateLoop(self.config.rate_hz, self.stop)
        while not self.stop.is_set():
            if self.config.only_when_subscribed and not self.publisher.matching:
                self.counters["camera_idle_no_subscriber"] += 1
            else:
                self.step()
            self.counters["camera_overruns"] += loop.tick()

    def step(self) -> CameraFrame | None:
        """Capture, stamp, encode and publish one frame; the frame (None on a capture error)."""
        cfg = self.config
        t0 = time.perf_counter()
        try:
            image = self.driver.capture(cfg.name, cfg.width_px, cfg.height_px)
        except DriverError as exc:
            self.counters["camera_errors"] += 1
            now = time.monotonic()
            if now - self._last_error_log_s >= ERROR_LOG_PERIOD_S:
                self._last_error_log_s = now
                log.warning("camera %s: %s", cfg.name, exc)
            return None
        t1 = time.perf_counter()
        rgb = image.rgb
        if rgb.shape != (cfg.height_px, cfg.width_px, 3):
            self.counters["camera_resized"] += 1
            resized = Image.fromarray(np.ascontiguousarray(rgb[..., :3]), "RGB").resize(
                (cfg.width_px, cfg.height_px)
            )
            rgb = np.array(resized)
        elif not rgb.flags.writeable:
            rgb = rgb.copy()
        frame_stamp.encode(rgb, frame_stamp.stamp_ms_of(image.stamp_ns))
        data = encode_jpeg(rgb, cfg.jpeg_quality)
        t2 = time.perf_counter()
        h = self.seq.next(origin_ns=image.stamp_ns)
        msg = CameraFrame(
            header=Header(h.seq, image.stamp_ns, image.stamp_ns, h.source, h.run_id),
            name=cfg.name,
            width=cfg.width_px,
            height=cfg.height_px,
            encoding="jpeg",
            data=data,
        )
        self.publisher.put(msg)
        self.latency.add("camera_capture", (t1 - t0) * 1e3)
        self.latency.add("camera_encode", (t2 - t1) * 1e3)
        self.latency.add_ns("camera_capture->sent", image.stamp_ns, now_ns())
        self.counters["camera_frames"] += 1
        self.last_size_bytes = len(data)
        self.rate.tick()
        return msg
