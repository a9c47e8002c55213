"""The WebXR tracker source: standalone headsets (Meta Quest, Pico, Apple Vision Pro) stream
their poses from a web page the gateway serves.

One port serves both the page (HTTP(S) ``GET /`` -> ``services/tracker_gateway/webxr/``) and
the WebSocket (``/ws``). The page enters an immersive session and sends one ``pose`` frame per
XR animation frame (the headset's display rate); the protocol is in ``webxr_protocol.py`` and
``docs/webxr.md``. Poses are converted from WebXR's y-up frame to the z-up VR world frame
(``webxr_frames.py``).

Session integrity: a WebSocket upgrade without an ``Origin`` header (not a browser page) or
from another origin is refused (403). Every ``hello`` must carry the session token
(``config.token``, else a fresh ``secrets.token_urlsafe(16)`` at each start): the gateway logs
the operator URL with it in the fragment (``http(s)://host:port/#token=...``, whatever the log
level) and the page sends it back. A missing or wrong token is refused (``refused``, close
4004), takeover or not: a stray client can neither claim a free session nor take one over,
because either way its pose stream (deadman included) would drive the robot. Refusals are
counted in ``status()`` (``refused_no_origin``, ``refused_cross_origin``, ``refused_token``,
``refused_takeovers``) and logged as warnings at most once a second.

Session ownership: the first page with the token that says ``hello`` owns the session. Another
page is refused with a message naming the owner, unless it explicitly asks for a takeover (and
the config allows it): the takeover is logged as a warning, the old page is told ``taken_over``
and closed, and ``status()["takeovers"]`` counts it. Never a silent takeover.

Bad frames: frames over ``max_frame_bytes`` or failing validation are answered with an
``error`` frame, counted by code in ``status()["rejected"]``, and the connection stays open.
Only frames over ``hard_max_frame_bytes`` (a DoS guard) close the connection (code 1009).

WebXR has no waist tracker: ``torso_yaw_source`` chooses what drives torso yaw: ``hold`` (no
waist pose, the gateway holds the torso) or ``headset_yaw_filtered`` (a waist pose synthesised
from the headset's heading through a low-pass filter, see :class:`HeadYawFilter`).

The robot in the headset: the gateway attaches a view feed (:meth:`WebXRSource.attach_view`,
``headset_view.py``); the owner page then gets the robot's geometry once (a binary frame right
after ``welcome``), its measured and IK poses at the frame rate the page reports (``display``)
and the newest camera images, each newest-wins, from one sender task per connection
(:meth:`WebXRSource._view_loop`). The page's JavaScript dependencies (three.js, msgpack) are
served from the verified vendor cache under ``/vendor/`` (``webxr_vendor.py``).

The in-headset status: the gateway calls :meth:`WebXRSource.set_status` with a JSON-able dict
(``enabled``, ``engaged_sets``, ``grasps``/``grasp_type``, ``latency_ms``, ``calibrated``,
``message``...); it is pushed to the page on change (at most ``status_max_rate_hz``) and every
``1 / status_rate_hz`` [s].
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hmac
import http
import json
import logging
import math
import mimetypes
import re
import secrets
import ssl
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from astro_teleop.common.config import ConfigError, require_positive
from astro_teleop.common.messages import now_ns
from astro_teleop.common.runtime import RateMeter
from astro_teleop.services.tracker_gateway.hand_gestures import (
    HandGestureConfig,
    HandGestureRecogniser,
)
from astro_teleop.services.tracker_gateway.sources.base import (
    LatestSample,
    RawTrackerSample,
    TrackerSource,
    TrackerSourceError,
    ViewFeed,
    ViewStream,
    register_source,
)
from astro_teleop.services.tracker_gateway.sources.webxr_frames import HeadYawFilter
from astro_teleop.services.tracker_gateway.sources.webxr_protocol import (
    GAMEPAD_LAYOUTS,
    Display,
    Hello,
    Ping,
    PoseFrame,
    ProtocolError,
    controller_input_from_gamepad,
    hands_to_zup,
    layout_for_profiles,
    parse_frame,
    poses_to_zup,
    reply,
)
from astro_teleop.services.tracker_gateway.webxr_vendor import (
    VendorError,
    ensure_vendor,
    served_path,
)

log = logging.getLogger("astro_teleop.tracker_gateway.webxr")
_ws_log = logging.getLogger("astro_teleop.tracker_gateway.webxr.websockets")
_ws_log.setLevel(logging.WARNING)  # websockets logs every static file served at INFO
_url_log = logging.getLogger("astro_teleop.tracker_gateway.webxr.url")
# The operator URL (with the token) shows at any --log-level: no page connects without it.
_url_log.setLevel(logging.INFO)

PAGE_DIR = Path(__file__).resolve().parent.parent / "webxr"
"""The operator page: ``index.html`` and its JS modules (no build step, nothing remote)."""
VENDOR_PREFIX = "/vendor/"
"""Where the page's verified third-party modules are served (``webxr_vendor.PACKAGES``)."""
WS_PATH = "/ws"
CLOSE_REFUSED = 4001
CLOSE_TAKEN_OVER = 4002
CLOSE_NO_HELLO = 4003
CLOSE_UNAUTHORIZED = 4004
TOKEN_PATTERN = re.compile(r"[A-Za-z0-9_-]{16,128}")
"""A configured session token: 16..128 URL-safe characters (they go in the page's URL)."""
WARNING_PERIOD_S = 1.0
MAX_VIEW_IN_FLIGHT = 3
"""Binary frames sent to a page that acknowledges them (``view_rx``) but not yet acknowledged:
no more are sent until it catches up (a stalled page gets the newest state, not a backlog)."""
"""Refusal warnings of one kind are logged at most once per period [s] (all are counted)."""

DEFAULT_PROFILE_LAYOUTS = {
    "meta-quest-touch-plus": "quest_touch",
    "meta-quest-touch-pro": "quest_touch",
    "oculus-touch-v3": "quest_touch",
    "oculus-touch-v2": "quest_touch",
    "oculus-touch": "quest_touch",
    "pico-4": "quest_touch",
    "pico-neo3": "quest_touch",
}


@dataclass
class WebXRConfig:
    """``[source.options]`` of the ``webxr`` source.

    Attributes:
        host: interface to listen on (``0.0.0.0``: every interface; ``127.0.0.1`` for a
            USB-tethered headset with ``adb reverse``).
        port: TCP port of the page and the WebSocket (0: any free port, for tests).
        certfile: PEM server certificate (chain) for HTTPS; None serves plain HTTP, which
            browsers only treat as secure (WebXR-capable) on ``localhost``/``127.0.0.1``.
        keyfile: PEM private key of ``certfile``.
        max_frame_bytes: larger frames are rejected with an error reply [bytes].
        hard_max_frame_bytes: larger frames close the connection (DoS guard) [bytes].
        hello_timeout_s: a connection that has not said ``hello`` by then is closed [s].
        allow_takeover: a second page may take the session over if it explicitly asks.
        token: the session token every page must present in its ``hello`` (16..128 URL-safe
            characters, see :data:`TOKEN_PATTERN`); None: a fresh ``secrets.token_urlsafe(16)``
            at each start. Fix it to keep bookmarked operator URLs valid across restarts.
        torso_yaw_source: ``hold`` (no waist pose) or ``headset_yaw_filtered``.
        torso_yaw_time_constant_s: time constant of the headset-yaw low-pass filter [s].
        waist_below_head_m: height of the synthesised waist below the headset [m].
        status_rate_hz: status push to the page when nothing changes [Hz].
        status_max_rate_hz: at most this many status pushes per second on change [Hz].
        default_layout: controller layout for profiles not in ``profile_layouts``.
        profile_layouts: WebXR input profile id -> controller layout name.
        page_dir: folder served as the page (None: the built-in page).
        vendor_dir: folder of the page's third-party modules (three.js, msgpack; None: the
            default cache, ``webxr_vendor.default_vendor_dir``).
        fetch_vendor: download (and verify) missing modules at start; false: missing ones
            are a start-up error naming ``astro-teleop webxr-assets``.
        hands: how tracked hands (no controllers) become the ``hand`` layout's pose and
            inputs (``[source.options.hands]``, see ``hand_gestures.py``).
    """

    host: str = "0.0.0.0"
    port: int = 8443
    certfile: Path | None = None
    keyfile: Path | None = None
    max_frame_bytes: int = 16384
    hard_max_frame_bytes: int = 1 << 20
    hello_timeout_s: float = 5.0
    allow_takeover: bool = True
    token: str | None = field(default=None, repr=False)
    torso_yaw_source: Literal["hold", "headset_yaw_filtered"] = "hold"
    torso_yaw_time_constant_s: float = 1.0
    waist_below_head_m: float = 0.6
    status_rate_hz: float = 4.0
    status_max_rate_hz: float = 30.0
    default_layout: str = "quest_touch"
    profile_layouts: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_PROFILE_LAYOUTS))
    page_dir: Path | None = None
    vendor_dir: Path | None = None
    fetch_vendor: bool = True
    hands: HandGestureConfig = field(default_factory=HandGestureConfig)

    def __post_init__(self) -> None:
        valid = ", ".join(sorted(GAMEPAD_LAYOUTS))
        for key, layout in [("default_layout", self.default_layout)] + [
            (f"profile_layouts.{k}", v) for k, v in self.profile_layouts.items()
        ]:
            if layout not in GAMEPAD_LAYOUTS:
                raise ConfigError(key, f"unknown layout {layout!r}; valid layouts: {valid}")
        if (self.certfile is None) != (self.keyfile is None):
            raise ConfigError("certfile", "give both certfile and keyfile, or neither (plain HTTP)")
        if not 0 < self.max_frame_bytes <= self.hard_max_frame_bytes:
            raise ConfigError("max_frame_bytes", "must be > 0 and <= hard_max_frame_bytes")
        require_positive(self, ("hello_timeout_s", "status_rate_hz", "status_max_rate_hz"))
        if self.torso_yaw_time_constant_s < 0:
            raise ConfigError("torso_yaw_time_constant_s", "must be >= 0 [s]")
        if self.token is not None and not (
            isinstance(self.token, str) and TOKEN_PATTERN.fullmatch(self.token)
        ):
            raise ConfigError(
                "token",
                "must be 16..128 URL-safe characters (A-Z, a-z, 0-9, '-', '_'); "
                "leave it unset for a fresh token at each start",
            )


@dataclass
class _Owner:
    conn: ServerConnection
    peer: str
    client: str
    session: str
    since_ns: int
    last_seq: int = -1
    view: ViewStream | None = None
    view_rate_hz: float = 0.0
    view_sent: int = 0
    """Binary frames sent to this page."""
    view_acked: int | None = None
    """Binary frames it says it received (``pose.view_rx``); None until it says."""

    def may_send_view(self) -> bool:
        """Whether another binary frame fits in the page's acknowledgement window."""
        return self.view_acked is None or self.view_sent - self.view_acked < MAX_VIEW_IN_FLIGHT

    """Robot updates per second to this page: its reported frame rate, clamped [Hz]."""


class _WarningLimiter:
    """Logs a warning at most once per ``period_s`` [s]; the next one says how many it dropped.

    Refusals come from the network: a client retrying in a loop must not flood the log.
    Used from the server's event loop thread only.
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._last = -math.inf
        self._dropped = 0

    def warning(self, msg: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._last < self.period_s:
            self._dropped += 1
            return
        if self._dropped:
            msg += " (and %d more like it, not logged, since the previous one %.1f s ago)"
            args = (*args, self._dropped, now - self._last)
        self._last, self._dropped = now, 0
        log.warning(msg, *args)


class WebXRSource(TrackerSource):
    """Serves the WebXR page and turns the owner page's frames into :class:`RawTrackerSample`."""

    shows_view = True

    def __init__(self, config: WebXRConfig) -> None:
        self.config = config
        self._token = config.token if config.token is not None else secrets.token_urlsafe(16)
        self._samples = LatestSample()
        self._seq = 0
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._status_changed: asyncio.Event | None = None
        self._ready = threading.Event()
        self._startup_error: BaseException | None = None
        self._port = 0
        self._owner: _Owner | None = None
        self._gateway_status: dict[str, Any] = {}
        self._yaw_filter = HeadYawFilter(
            config.torso_yaw_time_constant_s, config.waist_below_head_m
        )
        self._hands = HandGestureRecogniser(config.hands)
        self._rate = RateMeter()
        self._stats_lock = threading.Lock()
        self.rejected: dict[str, int] = {}
        self.refused = 0
        self.refused_no_origin = 0
        self.refused_cross_origin = 0
        self.refused_token = 0
        self.refused_takeovers = 0
        self.takeovers = 0
        self._origin_warnings = _WarningLimiter(WARNING_PERIOD_S)
        self._token_warnings = _WarningLimiter(WARNING_PERIOD_S)
        self.frames = 0
        self.last_error = ""
        self.last_rtt_ms: float | None = None
        self._view: ViewFeed | None = None
        self._vendor_dir: Path | None = None
        self.view_errors = 0

    # ------------------------------------------------------------------ TrackerSource

    @property
    def port(self) -> int:
        """The TCP port actually bound (useful with ``port = 0``)."""
        return self._port

    @property
    def url(self) -> str:
        """The page's address, without the token (as in :meth:`status`)."""
        scheme = "https" if self.config.certfile else "http"
        host = (
            "localhost" if self.config.host in ("0.0.0.0", "127.0.0.1", "::") else self.config.host
        )
        return f"{scheme}://{host}:{self._port}/"

    @property
    def operator_url(self) -> str:
        """The URL to open on the headset: :attr:`url` with the session token in its fragment
        (``#token=...``; a browser never sends the fragment in an HTTP request)."""
        return f"{self.url}#token={self._token}"

    def attach_view(self, feed: ViewFeed) -> None:
        self._view = feed

    def open(self) -> None:
        if self._thread is not None:
            return
        ssl_ctx = self._ssl_context()
        page_dir = (self.config.page_dir or PAGE_DIR).resolve()
        if not (page_dir / "index.html").is_file():
            raise TrackerSourceError(f"webxr: no index.html in page_dir {page_dir}")
        try:
            self._vendor_dir = ensure_vendor(
                self.config.vendor_dir, fetch_missing=self.config.fetch_vendor
            ).resolve()
        except VendorError as exc:
            raise TrackerSourceError(f"webxr: {exc}") from exc
        self._page_dir = page_dir
        self._ready.clear()
        self._thread = threading.Thread(
            target=self._run, args=(ssl_ctx,), name="webxr-server", daemon=True
        )
        self._thread.start()
        self._ready.wait(10.0)
        if self._startup_error is not None or not self._ready.is_set():
            err = self._startup_error
            self.close()
            raise TrackerSourceError(
                f"webxr: cannot listen on {self.config.host}:{self.config.port}: {err}"
            ) from err
        _url_log.info(
            "WebXR operator page: open %s on the headset (WebSocket %s; the #token part is the "
            "session credential)",
            self.operator_url,
            WS_PATH,
        )

    def read(self, timeout_s: float) -> RawTrackerSample | None:
        return self._samples.read(timeout_s)

    @property
    def superseded(self) -> int:
        """Samples replaced by a newer one before the gateway read them."""
        return self._samples.superseded

    def close(self) -> None:
        loop, stop, thread = self._loop, self._stop, self._thread
        if loop is not None and stop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(stop.set)
            except RuntimeError:  # the loop closed between the check and the call
                log.debug("webxr loop already closed")
        if thread is not None:
            thread.join(5.0)
            if thread.is_alive():
                log.warning("webxr server thread did not stop within 5 s")
        self._thread = None
        self._loop = None

    def status(self) -> dict[str, Any]:
        owner = self._owner
        with self._stats_lock:
            return {
                "url": self.url,
                "connected": owner is not None,
                "owner": owner.peer if owner else "",
                "client": owner.client if owner else "",
                "session": owner.session if owner else "",
                "frames": self.frames,
                "rate_hz": round(self._rate.hz, 2),
                "rtt_ms": self.last_rtt_ms,
                "rejected": dict(self.rejected),
                "refused": self.refused,
                "refused_no_origin": self.refused_no_origin,
                "refused_cross_origin": self.refused_cross_origin,
                "refused_token": self.refused_token,
                "refused_takeovers": self.refused_takeovers,
                "takeovers": self.takeovers,
                "superseded": self._samples.superseded,
                "last_error": self.last_error,
                "view_rate_hz": owner.view_rate_hz if owner else 0.0,
                "view_errors": self.view_errors,
                **(self._view.status() if self._view is not None else {}),
            }

    def set_status(self, status: dict[str, Any]) -> None:
        """The gateway's state for the in-headset display; pushed to the page (thread-safe).

        ``status`` must be JSON-able (dataclasses are converted); raises ValueError otherwise.
        """
        plain = _jsonable(status)
        try:
            json.dumps(plain, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"webxr set_status: not JSON-able: {exc}") from None
        if plain == self._gateway_status:
            return
        self._gateway_status = plain
        loop, changed = self._loop, self._status_changed
        if loop is not None and changed is not None and not loop.is_closed():
            loop.call_soon_threadsafe(changed.set)

    # ------------------------------------------------------------------ server

    def _ssl_context(self) -> ssl.SSLContext | None:
        cfg = self.config
        if cfg.certfile is None or cfg.keyfile is None:
            return None
        for name, path in (("certfile", cfg.certfile), ("keyfile", cfg.keyfile)):
            if not Path(path).is_file():
                raise TrackerSourceError(
                    f"webxr: {name} {path} not found; generate one with "
                    "`astro-teleop certs --out <dir> --ip <station address>` (docs/webxr.md)"
                )
        ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
        try:
            ctx.load_cert_chain(str(cfg.certfile), str(cfg.keyfile))
        except (ssl.SSLError, OSError) as exc:
            raise TrackerSourceError(
                f"webxr: cannot load {cfg.certfile} / {cfg.keyfile}: {exc}"
            ) from exc
        return ctx

    def _run(self, ssl_ctx: ssl.SSLContext | None) -> None:
        try:
            asyncio.run(self._serve(ssl_ctx))
        except Exception as exc:  # reported to open(); the thread must not die silently
            log.exception("webxr server stopped")
            self._startup_error = exc
            self._ready.set()

    async def _serve(self, ssl_ctx: ssl.SSLContext | None) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self._status_changed = asyncio.Event()
        try:
            server: Server = await serve(
                self._handle,
                self.config.host,
                self.config.port,
                ssl=ssl_ctx,
                process_request=self._process_request,
                max_size=self.config.hard_max_frame_bytes,
                compression=None,
                ping_interval=5.0,
                ping_timeout=10.0,
                close_timeout=1.0,
                server_header=None,
                logger=_ws_log,
            )
        except OSError as exc:
            self._startup_error = exc
            self._ready.set()
            return
        async with server:
            self._port = next(iter(server.sockets)).getsockname()[1]
            self._ready.set()
            pusher = asyncio.create_task(self._push_status_loop())
            await self._stop.wait()
            pusher.cancel()
            owner = self._owner
            if owner is not None:
                await owner.conn.close(1001, "gateway shutting down")

    def _process_request(self, conn: ServerConnection, request: Request) -> Response | None:
        path = request.path.split("?", 1)[0]
        is_upgrade = "websocket" in request.headers.get("Upgrade", "").lower()
        if is_upgrade:
            if path != WS_PATH:
                return conn.respond(http.HTTPStatus.NOT_FOUND, f"WebSocket is at {WS_PATH}\n")
            return self._check_origin(conn, request)
        return self._static(path)

    def _check_origin(self, conn: ServerConnection, request: Request) -> Response | None:
        """403 for an upgrade without an ``Origin`` (browsers always send one) or from another
        origin (a different web page the headset visits); None lets the upgrade through."""
        origin = request.headers.get("Origin")
        host = request.headers.get("Host", "")
        if origin is None:
            with self._stats_lock:
                self.refused_no_origin += 1
            self._origin_warnings.warning(
                "refused WebSocket from %s: no Origin header (not a browser page)", _peer(conn)
            )
            return conn.respond(
                http.HTTPStatus.FORBIDDEN,
                "WebSocket refused: no Origin header; connect from the operator page\n",
            )
        if origin.split("://", 1)[-1] != host:
            with self._stats_lock:
                self.refused_cross_origin += 1
            self._origin_warnings.warning(
                "refused cross-origin WebSocket from %s (origin %s, host %s)",
                _peer(conn),
                origin[:128],
                host[:128],
            )
            return conn.respond(
                http.HTTPStatus.FORBIDDEN,
                "WebSocket refused: cross-origin; connect from the operator page\n",
            )
        return None

    def _static(self, path: str) -> Response:
        if path.startswith(VENDOR_PREFIX) and self._vendor_dir is not None:
            found = served_path(self._vendor_dir, path.removeprefix(VENDOR_PREFIX))
            if found is None:
                return _response(http.HTTPStatus.NOT_FOUND, b"not found\n", "text/plain")
            target = found
        else:
            rel = "index.html" if path in ("", "/") else path.lstrip("/")
            target = (self._page_dir / rel).resolve()
            if not target.is_relative_to(self._page_dir) or not target.is_file():
                return _response(http.HTTPStatus.NOT_FOUND, b"not found\n", "text/plain")
        ctype = {".js": "text/javascript", ".mjs": "text/javascript"}.get(target.suffix)
        ctype = ctype or mimetypes.guess_type(target.name)[0] or "application/octet-stream"
        if ctype.startswith("text/"):
            ctype += "; charset=utf-8"
        return _response(http.HTTPStatus.OK, target.read_bytes(), ctype)

    async def _handle(self, conn: ServerConnection) -> None:
        peer = _peer(conn)
        try:
            first = await asyncio.wait_for(conn.recv(), self.config.hello_timeout_s)
        except TimeoutError:
            await conn.close(CLOSE_NO_HELLO, "no hello")
            return
        except ConnectionClosed:
            return
        try:
            hello = parse_frame(first, self.config.max_frame_bytes)
            if not isinstance(hello, Hello):
                raise ProtocolError("invalid", "the first frame must be a hello")
        except ProtocolError as exc:
            self._count(exc)
            await _send(conn, reply("error", code=exc.code, detail=exc.detail, count=1))
            await conn.close(CLOSE_NO_HELLO, "first frame must be a valid hello")
            return
        if not self._token_matches(hello.token):
            await self._refuse_token(conn, peer, hello)
            return
        owner: _Owner | None = None
        try:
            owner = await self._claim(conn, peer, hello)
            if owner is not None:
                await self._serve_owner(owner)
        finally:
            if owner is not None and self._owner is owner:
                self._owner = None
                self._yaw_filter.reset()
                self._hands.reset()
                log.info("WebXR page %s disconnected (session %s)", peer, owner.session)

    def _token_matches(self, token: str) -> bool:
        """Constant-time comparison with the session token (any string, even a lone surrogate)."""
        return hmac.compare_digest(
            token.encode("utf-8", "surrogatepass"), self._token.encode("utf-8")
        )

    async def _refuse_token(self, conn: ServerConnection, peer: str, hello: Hello) -> None:
        """Refuse a hello without the right token: say what is missing, never the token, and
        nothing about the session (its owner) either."""
        what = "takeover" if hello.takeover else "connection"
        if hello.token:
            code = "token_wrong"
            problem = "the session token in this page's URL is not this gateway's (restarted?)"
        else:
            code = "token_missing"
            problem = "this page's URL has no session token"
        reason = (
            f"{what} refused: {problem}; open the operator URL the gateway printed at start "
            "(it ends in #token=...)"
        )
        with self._stats_lock:
            if hello.takeover:
                self.refused_takeovers += 1
            else:
                self.refused_token += 1
        self._token_warnings.warning("refused WebXR %s from %s: %s", what, peer, code)
        await _send(conn, reply("refused", code=code, reason=reason))
        await conn.close(CLOSE_UNAUTHORIZED, "session token missing or wrong")

    async def _claim(self, conn: ServerConnection, peer: str, hello: Hello) -> _Owner | None:
        current = self._owner
        took_over_from = ""
        if current is not None:
            if not (hello.takeover and self.config.allow_takeover):
                with self._stats_lock:
                    self.refused += 1
                since = time.strftime("%H:%M:%S", time.localtime(current.since_ns / 1e9))
                how = (
                    "reconnect with takeover to replace it"
                    if self.config.allow_takeover
                    else "takeover is disabled in the gateway config"
                )
                code = "owned" if self.config.allow_takeover else "takeover_disabled"
                reason = (
                    f"another operator page ({current.peer}) owns the session since {since}; {how}"
                )
                log.warning("refused WebXR page %s: %s", peer, reason)
                await _send(conn, reply("refused", code=code, reason=reason, owner=current.peer))
                await conn.close(CLOSE_REFUSED, "session owned by another page")
                return None
            took_over_from = current.peer
            log.warning(
                "WebXR page %s TAKES OVER the session from %s (explicit takeover request)",
                peer,
                current.peer,
            )
            with self._stats_lock:
                self.takeovers += 1
        owner = _Owner(conn, peer, hello.client, uuid.uuid4().hex[:8], now_ns())
        self._owner = owner  # before any await: no third page can slip in between
        self._yaw_filter.reset()
        self._hands.reset()
        if current is not None:
            await _send(current.conn, reply("taken_over", by=peer))
            await current.conn.close(CLOSE_TAKEN_OVER, "session taken over by another page")
        log.info("WebXR page %s (%s) owns session %s", peer, hello.client, owner.session)
        await _send(
            conn,
            reply(
                "welcome",
                session=owner.session,
                server_ns=now_ns(),
                max_frame_bytes=self.config.max_frame_bytes,
                took_over_from=took_over_from,
                torso_yaw_source=self.config.torso_yaw_source,
            ),
        )
        await _send(conn, self._status_frame())
        if self._view is not None:
            owner.view = self._view.open_stream()
            owner.view_rate_hz = owner.view.robot_rate_hz
            await _send(conn, owner.view.geometry_frame())
            owner.view_sent += 1
        return owner

    async def _serve_owner(self, owner: _Owner) -> None:
        sender = asyncio.create_task(self._view_loop(owner)) if owner.view is not None else None
        try:
            await self._receive_from_owner(owner)
        finally:
            if sender is not None:
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await sender

    async def _view_loop(self, owner: _Owner) -> None:
        """Send the robot's poses at the page's frame rate and each camera's newest image at
        most ``camera_period_s`` apart, newest wins: a frame is made from the latest state only
        when it is sent, and only when it fits in the page's acknowledgement window (at most
        :data:`MAX_VIEW_IN_FLIGHT` unacknowledged), so nothing stale queues in the socket
        buffers while the page or the link stalls. A late tick does not cause a burst (the
        schedule restarts from now)."""
        stream = owner.view
        if stream is None:
            return
        loop = asyncio.get_running_loop()
        next_robot = next_camera = loop.time()
        try:
            while True:
                if loop.time() >= next_robot:
                    frame = stream.robot_frame() if owner.may_send_view() else None
                    if frame is not None:
                        owner.view_sent += 1
                        await owner.conn.send(frame)
                    next_robot = max(next_robot + 1.0 / owner.view_rate_hz, loop.time())
                if loop.time() >= next_camera:
                    for image in stream.camera_frames() if owner.may_send_view() else []:
                        owner.view_sent += 1
                        await owner.conn.send(image)
                    next_camera = max(next_camera + stream.camera_period_s, loop.time())
                await asyncio.sleep(max(0.0, min(next_robot, next_camera) - loop.time()))
        except ConnectionClosed:
            log.debug("view stream to %s ended with its connection", owner.peer)
        except Exception:  # a failing view must not take the operator's pose stream down
            with self._stats_lock:
                self.view_errors += 1
            log.exception("robot view to %s stopped", owner.peer)

    async def _receive_from_owner(self, owner: _Owner) -> None:
        conn = owner.conn
        last_error_reply = 0.0
        suppressed = 0
        async for message in conn:
            received_ns = now_ns()
            try:
                frame = parse_frame(message, self.config.max_frame_bytes)
                if isinstance(frame, PoseFrame):
                    if frame.seq <= owner.last_seq:
                        raise ProtocolError(
                            "out_of_order", f"seq {frame.seq} after {owner.last_seq}"
                        )
                    owner.last_seq = frame.seq
                    if frame.view_rx is not None:  # the page's acknowledgement of the view
                        owner.view_acked = min(frame.view_rx, owner.view_sent)
                    self._publish(frame, received_ns)
                elif isinstance(frame, Ping):
                    await _send(
                        conn, reply("pong", id=frame.id, t_ms=frame.t_ms, server_ns=now_ns())
                    )
                elif isinstance(frame, Display):
                    if owner.view is not None:
                        owner.view_rate_hz = owner.view.clamp_rate(frame.rate_hz)
                else:
                    raise ProtocolError("invalid", "hello was already received")
            except ProtocolError as exc:
                self._count(exc)
                now = time.monotonic()
                if now - last_error_reply >= 0.1:  # at most 10 error replies a second
                    await _send(
                        conn,
                        reply("error", code=exc.code, detail=exc.detail, count=suppressed + 1),
                    )
                    last_error_reply, suppressed = now, 0
                else:
                    suppressed += 1

    def _publish(self, frame: PoseFrame, received_ns: int) -> None:
        sensed_ns = received_ns - frame.age_ns()
        poses = poses_to_zup(frame)
        if self.config.torso_yaw_source == "headset_yaw_filtered" and "head" in poses:
            waist = self._yaw_filter.update(poses["head"], sensed_ns * 1e-9)
            if waist is not None:
                poses["waist"] = waist
        controllers = {
            side: controller_input_from_gamepad(
                side,
                pad,
                layout_for_profiles(
                    pad.profiles, self.config.profile_layouts, self.config.default_layout
                ),
            )
            for side, pad in frame.inputs.items()
        }
        # Tracked hands: the gestures on the sensing clock; a hand not in this frame releases.
        for side, hand in self._hands.update(hands_to_zup(frame), sensed_ns * 1e-9).items():
            poses[side] = hand.pose
            controllers[side] = hand.controller
        with self._stats_lock:
            self.frames += 1
            self.last_rtt_ms = frame.rtt_ms
        self._rate.tick()
        self._seq += 1
        self._samples.put(
            RawTrackerSample(
                sensed_ns=sensed_ns, poses=poses, controllers=controllers, seq=self._seq
            )
        )

    def _count(self, exc: ProtocolError) -> None:
        with self._stats_lock:
            self.rejected[exc.code] = self.rejected.get(exc.code, 0) + 1
            self.last_error = str(exc)
        log.debug("rejected WebXR frame: %s", exc)

    def _status_frame(self) -> str:
        return reply(
            "status",
            gateway=self._gateway_status,
            source={
                "frames": self.frames,
                "rate_hz": round(self._rate.hz, 1),
                "rejected": sum(self.rejected.values()),
                "takeovers": self.takeovers,
            },
        )

    async def _push_status_loop(self) -> None:
        if self._status_changed is None:
            return
        period_s = 1.0 / self.config.status_rate_hz
        min_gap_s = 1.0 / self.config.status_max_rate_hz
        while True:
            with contextlib.suppress(TimeoutError):  # the periodic push
                await asyncio.wait_for(self._status_changed.wait(), period_s)
            self._status_changed.clear()
            owner = self._owner
            if owner is not None:
                await _send(owner.conn, self._status_frame())
            await asyncio.sleep(min_gap_s)


def _response(status: http.HTTPStatus, body: bytes, content_type: str) -> Response:
    headers = Headers(
        [
            ("Content-Type", content_type),
            ("Content-Length", str(len(body))),
            ("Cache-Control", "no-store"),
            ("X-Content-Type-Options", "nosniff"),
        ]
    )
    return Response(status.value, status.phrase, headers, body)


async def _send(conn: ServerConnection, data: str | bytes) -> None:
    try:
        await conn.send(data)
    except ConnectionClosed:
        log.debug("send to a closed WebXR connection dropped")


def _peer(conn: ServerConnection) -> str:
    addr = conn.remote_address
    return f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)


def _jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(dataclasses.asdict(obj))
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return obj


@register_source("webxr", WebXRConfig)
def make_webxr_source(config: WebXRConfig) -> TrackerSource:
    return WebXRSource(config)
