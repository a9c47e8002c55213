"""The mixed-reality preview service: Zenoh in, a viser page out, virtual trackers back in.

Threads: Zenoh callbacks only decode into :class:`~astro_teleop.common.runtime.Inbox` es (never
render); one render thread (the caller of :meth:`MrPreview.run`) builds a scene frame at
``render_rate_hz`` from the latest messages and pushes it in one ``server.atomic()`` batch,
refreshes the status panel and publishes diagnostics; one thread publishes virtual tracker
frames at ``virtual_rate_hz`` while they are on.
"""

from __future__ import annotations

import logging
import threading
import time

import viser

from astro_teleop.common.messages import (
    Diagnostics,
    DropCounter,
    IkPreview,
    JointState,
    SequenceCounter,
    TrackerFrame,
    now_ns,
)
from astro_teleop.common.node import ServiceNode
from astro_teleop.common.runtime import Inbox, LatencyStats, Publisher, RateLoop, Received
from astro_teleop.common.startup import StartupError, require_free_tcp_port
from astro_teleop.common.zenoh_session import open_session
from astro_teleop.services.mr_preview.config import PreviewConfig
from astro_teleop.services.mr_preview.robot import PreviewRobot, load_preview_robot
from astro_teleop.services.mr_preview.scene import PoseWxyz, SceneBuilder, se3_to_wxyz
from astro_teleop.services.mr_preview.shapes import ShapeLayer
from astro_teleop.services.mr_preview.status import StatusBoard
from astro_teleop.services.mr_preview.virtual_trackers import VirtualTrackers
from astro_teleop.services.mr_preview.viser_view import ViserView

log = logging.getLogger("astro_teleop.preview")

SERVICE = "preview"


class MrPreview:
    """The preview service. ``run(stop)`` blocks until ``stop`` is set.

    Attributes (for tests and embedding): ``server`` and ``view`` once ``ready`` is set,
    ``virtual`` (virtual tracker state), ``drops`` (malformed inbound messages by reason),
    ``latency`` (``bridge->preview``/``ik->preview`` transport age, ``render_update`` cost and
    ``render_age``, all [ms]), ``virtual_frames`` (tracker frames published).
    """

    def __init__(self, config: PreviewConfig, robot: PreviewRobot | None = None) -> None:
        self.cfg = config
        self.keys = config.network.keys()
        self.robot = (
            robot
            if robot is not None
            else load_preview_robot(config.robot_config, config.network.robot_id)
        )
        self.builder = SceneBuilder(
            robot=self.robot,
            visual=ShapeLayer(self.robot.model, self.robot.visual_model),
            collision=ShapeLayer(self.robot.model, self.robot.collision_model),
            near_contact_m=config.near_contact_m,
            eye_frame=self.robot.first_person_frame,
        )
        for name, frame in self.tracker_frames.items():
            if not self.robot.model.existFrame(frame):
                raise ValueError(f"tracker_frames.{name}: robot has no frame {frame!r}")
        if not self.robot.model.existFrame(self.robot.first_person_frame):
            raise ValueError(
                f"first_person_frame: robot has no frame {self.robot.first_person_frame!r}"
            )
        self.drops = DropCounter()
        self.latency = LatencyStats(window=500)
        self.status = StatusBoard()
        self.joint_state: Inbox[JointState] = Inbox(
            JointState,
            self.drops,
            validate=self.builder.validate_joint_state,
            on_message=self._age("bridge->preview"),
            exclusive=True,
        )
        self.ik_preview: Inbox[IkPreview] = Inbox(
            IkPreview,
            self.drops,
            validate=self.builder.validate_ik_preview,
            on_message=self._age("ik->preview"),
            exclusive=True,
        )
        self.trackers: Inbox[TrackerFrame] = Inbox(
            TrackerFrame, self.drops, validate=self.builder.validate_trackers
        )
        self.diagnostics: Inbox[Diagnostics] = Inbox(
            Diagnostics, self.drops, on_message=self.status.on_diagnostics
        )
        self.virtual = VirtualTrackers(grasp_types=list(self.robot.grasp_types))
        self.virtual_frames = 0
        self._tracker_pub: Publisher | None = None
        self.server: viser.ViserServer | None = None
        self.view: ViserView | None = None
        self.ready = threading.Event()
        self._scene_lock = threading.Lock()
        self._seq = SequenceCounter(f"{SERVICE}/{config.network.instance}")

    def _age(self, stage: str):  # type: ignore[no-untyped-def]
        def on_message(rec: Received) -> None:  # type: ignore[type-arg]
            self.latency.add_ns(stage, rec.msg.header.stamp_ns, rec.received_ns)

        return on_message

    @property
    def tracker_frames(self) -> dict[str, str]:
        """Tracker name -> the robot frame its virtual tracker starts at."""
        return self.robot.tracker_frames

    @property
    def url(self) -> str:
        return f"http://{self.cfg.host}:{self.cfg.port}"

    def tracker_start_poses(self) -> dict[str, PoseWxyz]:
        """Current measured pose of each tracker's robot frame (virtual tracker start)."""
        with self._scene_lock:
            return {
                name: se3_to_wxyz(self.builder.solid.frame_pose(frame))
                for name, frame in self.tracker_frames.items()
            }

    def run(self, stop: threading.Event) -> None:
        keys = self.keys
        halt = threading.Event()
        # viser would silently serve on the next free port: the operator would then look at
        # whatever else answers on this one.
        require_free_tcp_port(self.cfg.host, self.cfg.port, "preview")
        with (
            open_session(self.cfg.zenoh) as session,
            ServiceNode(
                session,
                keys,
                SERVICE,
                self.cfg.diagnostics_rate_hz,
                on_liveliness=self.status.on_liveliness,
                tls=self.cfg.zenoh.tls,
            ) as node,
        ):
            node.subscribe(keys.joint_state, self.joint_state)
            node.subscribe(keys.ik_preview, self.ik_preview)
            node.subscribe(keys.trackers, self.trackers)
            node.subscribe(keys.all_diagnostics, self.diagnostics)
            # Virtual trackers are switched on in the page; with TLS the router may refuse
            # them to this role (then they are counted, not sent).
            tracker_pub = node.publisher(keys.trackers, optional=True)
            self._tracker_pub = tracker_pub
            node.announce()
            # Browsers open speculative connections that close before the handshake; the
            # websockets library logs each as an error with a traceback.
            logging.getLogger("websockets.server").setLevel(logging.CRITICAL)
            server = viser.ViserServer(host=self.cfg.host, port=self.cfg.port, verbose=False)
            if server.get_port() != self.cfg.port:  # taken since the check: viser moved on
                server.stop()
                raise StartupError(f"preview port {self.cfg.port} was taken while starting")
            publisher = threading.Thread(
                target=self._virtual_loop, args=(halt, tracker_pub), name="preview-virtual"
            )
            try:
                self.server = server
                self.view = ViserView(
                    server,
                    self.builder.visual,
                    self.builder.collision,
                    self.cfg,
                    self.virtual,
                    self.tracker_start_poses,
                )
                publisher.start()
                self.ready.set()
                log.info("preview at %s", self.url)
                self._render_loop(stop, node)
            finally:
                halt.set()
                if publisher.is_alive():
                    publisher.join(timeout=1.0)
                server.stop()

    # ------------------------------------------------------------------ loops

    def _render_loop(self, stop: threading.Event, node: ServiceNode) -> None:
        view = self.view
        if view is None:
            raise RuntimeError("view not built")
        loop = RateLoop(self.cfg.render_rate_hz, stop)
        status_period_s = 1.0 / self.cfg.status_rate_hz
        next_status = time.perf_counter()
        while not stop.is_set():
            js, ik, tr = self.joint_state.latest(), self.ik_preview.latest(), self.trackers.latest()
            t0 = time.perf_counter()
            with self._scene_lock:
                frame = self.builder.build(js, ik, tr)
            if not frame.empty:
                view.apply(frame)
                t1 = time.perf_counter()
                self.latency.add("render_update", (t1 - t0) * 1e3)
                newest = max((r.received_ns for r in (js, ik, tr) if r is not None), default=0)
                self.latency.add_ns("render_age", newest, now_ns())
            now = time.perf_counter()
            if now >= next_status:
                next_status = now + status_period_s
                operator = self.virtual.operator() if self.virtual.on else None
                view.set_status(
                    self.status.markdown(now_ns(), js, ik, operator, self.cfg.stale_after_ms)
                )
            if node.diagnostics_due():
                node.diagnostics.put(self._diagnostics(loop.rate.hz))
            loop.tick()

    def _virtual_loop(self, halt: threading.Event, pub: Publisher) -> None:
        loop = RateLoop(self.cfg.virtual_rate_hz, halt)
        while not halt.is_set():
            if self.virtual.on:
                pub.put(self.virtual.frame())
                self.virtual_frames += 1
            loop.tick()

    def _diagnostics(self, rate_hz: float) -> Diagnostics:
        counters = self.drops.counters()
        counters |= self.joint_state.counters() | self.ik_preview.counters()
        counters["virtual_frames"] = self.virtual_frames
        if self._tracker_pub is not None and self._tracker_pub.refused:
            counters["acl_refused_put_trackers"] = self._tracker_pub.refused
        clients = len(self.server.get_clients()) if self.server is not None else 0
        return Diagnostics(
            header=self._seq.next(),
            service=SERVICE,
            rate_hz=rate_hz,
            latencies=self.latency.summary(),
            counters=counters,
            values={"clients": float(clients)},
            status="virtual trackers on" if self.virtual.on else "ok",
        )
