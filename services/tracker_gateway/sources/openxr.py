"""The OpenXR tracker source: PC VR (SteamVR, Monado) through pyopenxr.

Tracks the headset, both controllers (Touch, Index, Vive wand bindings) and a Vive tracker on
the waist (``XR_HTCX_vive_tracker_interaction``, role ``/user/vive_tracker_htcx/role/waist``),
and delivers the same :class:`RawTrackerSample` as every source. The per-frame conversion is
the pure :func:`openxr_mapping.sample_from_snapshot` (unit-tested with fixtures, recorded from
Monado); this module only talks to the runtime: instance, session, action set and suggested
bindings, and one frame loop thread that syncs actions and locates spaces at each frame's
predicted display time.

Graphics: nothing is rendered, every frame is submitted with no layers. A runtime that offers
``XR_MND_headless`` (Monado) gets a session with no graphics binding (``graphics = "auto"`` or
``"headless"``: no display, no window, no GPU context in this process). Other runtimes
(SteamVR) need a graphics binding: an OpenGL context on a hidden GLFW window
(``XR_KHR_opengl_enable``), which needs a display.

The runtime going away (``monado-service`` or SteamVR stopped or crashed: instance or session
lost, IPC failures) is not fatal once the session has run: the source says so in
:meth:`OpenXRSource.status` (``state``, ``running`` false, ``runtime_losses``) and in one
warning, delivers no samples (the gateway's sample age grows, the IK holds), retries every
``reconnect_interval_s`` and logs when the session runs again (``reconnects``).

``open()`` fails at once with a :class:`TrackerSourceError` saying what is missing:
pyopenxr (``pip install astro-teleop[openxr]``) or an OpenXR runtime (install SteamVR or
Monado, make it the active runtime or set ``XR_RUNTIME_JSON``).

``sensed_ns``: the wall-clock time when the frame's poses were located (they are predicted for
the display time, one or two frames ahead).
"""

from __future__ import annotations

import ctypes
import importlib
import logging
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, Literal

from astro_teleop.common.config import ConfigError
from astro_teleop.common.messages import ControllerInput, Side, now_ns
from astro_teleop.services.tracker_gateway.sources.base import (
    LatestSample,
    RawTrackerSample,
    TrackerSource,
    TrackerSourceError,
    register_source,
)
from astro_teleop.services.tracker_gateway.sources.openxr_mapping import (
    BINDINGS,
    BOOL_ACTIONS,
    DEFAULT_PROFILE_LAYOUTS,
    FLOAT_ACTIONS,
    LAYOUT_BUTTONS,
    VEC2_ACTIONS,
    VIVE_TRACKER,
    AnalogPress,
    HandState,
    OpenXRSnapshot,
    sample_from_snapshot,
)
from astro_teleop.services.tracker_gateway.sources.webxr_frames import HeadYawFilter

log = logging.getLogger("astro_teleop.tracker_gateway.openxr")

HTCX_EXTENSION = "XR_HTCX_vive_tracker_interaction"
OPENGL_EXTENSION = "XR_KHR_opengl_enable"
HEADLESS_EXTENSION = "XR_MND_headless"
TIMESPEC_EXTENSION = "XR_KHR_convert_timespec_time"
INSTALL_PYOPENXR = "pyopenxr is not installed: pip install 'astro-teleop[openxr]'"
SIDES: tuple[Side, Side] = ("left", "right")
RUNNING_STATES = ("READY", "SYNCHRONIZED", "VISIBLE", "FOCUSED")


@dataclass
class OpenXRConfig:
    """``[source.options]`` of the ``openxr`` source.

    Attributes:
        app_name: application name shown by the runtime.
        reference_space: ``stage`` (floor-level, the room setup's origin) or ``local``.
        graphics: ``auto`` (headless when the runtime offers ``XR_MND_headless``, else
            OpenGL), ``headless`` (fail without the extension) or ``opengl`` (a hidden GLFW
            window: needs a display).
        waist_role: Vive tracker role used as the waist (``/user/vive_tracker_htcx/role/<r>``).
        require_waist: fail at open if the runtime lacks the Vive tracker extension.
        torso_yaw_source: without a tracked waist: ``hold`` (no waist pose) or
            ``headset_yaw_filtered`` (synthesised from the headset's heading).
        torso_yaw_time_constant_s: time constant of that low-pass filter [s].
        waist_below_head_m: height of the synthesised waist below the headset [m].
        analog_press: analog input (grip/trigger value) counts as pressed from here [0..1].
        analog_release: ... and as released from here down [0..1].
        default_layout: layout for interaction profiles not in ``profile_layouts``.
        profile_layouts: OpenXR interaction profile path -> controller layout name.
        startup_timeout_s: ``open()`` fails if the session is not running by then [s].
        reconnect_interval_s: after the runtime went away, retry this often [s].
        headless_rate_hz: frame rate of a headless session [Hz] (it has no display timing:
            ``xrWaitFrame`` does not pace it, poses are located at the current time).
    """

    app_name: str = "astro-teleop"
    reference_space: Literal["stage", "local"] = "stage"
    graphics: Literal["auto", "headless", "opengl"] = "auto"
    waist_role: str = "waist"
    require_waist: bool = False
    torso_yaw_source: Literal["hold", "headset_yaw_filtered"] = "hold"
    torso_yaw_time_constant_s: float = 1.0
    waist_below_head_m: float = 0.6
    analog_press: float = 0.6
    analog_release: float = 0.4
    default_layout: str = "quest_touch"
    profile_layouts: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_PROFILE_LAYOUTS))
    startup_timeout_s: float = 10.0
    reconnect_interval_s: float = 1.0
    headless_rate_hz: float = 90.0

    def __post_init__(self) -> None:
        valid = ", ".join(sorted(LAYOUT_BUTTONS))
        for key, layout in [("default_layout", self.default_layout)] + [
            (f"profile_layouts.{k}", v) for k, v in self.profile_layouts.items()
        ]:
            if layout not in LAYOUT_BUTTONS:
                raise ConfigError(key, f"unknown layout {layout!r}; valid layouts: {valid}")
        if not 0.0 <= self.analog_release < self.analog_press <= 1.0:
            raise ConfigError("analog_release", "need 0 <= analog_release < analog_press <= 1")
        if self.startup_timeout_s <= 0:
            raise ConfigError("startup_timeout_s", "must be > 0 [s]")
        if self.reconnect_interval_s <= 0:
            raise ConfigError("reconnect_interval_s", "must be > 0 [s]")
        if not 1.0 <= self.headless_rate_hz <= 1000.0:
            raise ConfigError("headless_rate_hz", "must be in 1..1000 [Hz]")


def import_pyopenxr() -> ModuleType:
    """``import xr`` or a TrackerSourceError saying how to install it."""
    try:
        return importlib.import_module("xr")
    except ImportError as exc:
        raise TrackerSourceError(f"openxr: {INSTALL_PYOPENXR} ({exc})") from None


def probe_runtime(xr: ModuleType) -> set[str]:
    """The active OpenXR runtime's extensions, or a TrackerSourceError naming what is missing."""
    runtime_json = os.environ.get("XR_RUNTIME_JSON", "")
    if runtime_json and not Path(runtime_json).is_file():
        raise TrackerSourceError(
            f"openxr: XR_RUNTIME_JSON={runtime_json} does not exist; point it at the runtime "
            "manifest of SteamVR (steamxr_linux64.json) or Monado (openxr_monado.json)"
        )
    try:
        props = xr.enumerate_instance_extension_properties()
    except xr.exception.XrException as exc:
        where = f"XR_RUNTIME_JSON={runtime_json}" if runtime_json else "XR_RUNTIME_JSON is unset"
        raise TrackerSourceError(
            f"openxr: no OpenXR runtime ({exc}); install SteamVR or Monado and make it the "
            f"active runtime, or set XR_RUNTIME_JSON to its manifest ({where})"
        ) from None
    names = set()
    for p in props:
        name = p.extension_name
        names.add(name.decode() if isinstance(name, bytes) else str(name))
    return names


def choose_graphics(mode: str, extensions: set[str]) -> Literal["headless", "opengl"]:
    """``headless`` or ``opengl`` for ``mode`` given the runtime's extensions, or a
    TrackerSourceError saying which extension is missing."""
    headless = [HEADLESS_EXTENSION, TIMESPEC_EXTENSION]
    if mode == "auto":
        mode = "headless" if all(e in extensions for e in headless) else "opengl"
    needed = headless if mode == "headless" else [OPENGL_EXTENSION]
    missing = [e for e in needed if e not in extensions]
    if missing:
        offered = sorted(e for e in extensions if e.endswith("_enable") or "headless" in e)
        raise TrackerSourceError(
            f"openxr: the runtime lacks {', '.join(missing)}, needed for graphics = {mode!r} "
            f"(its graphics extensions: {', '.join(offered) or 'none'})"
        )
    return "headless" if mode == "headless" else "opengl"


def describe_xr_error(exc: BaseException) -> str:
    """An ``XrException`` in one line: ``InstanceLostError: The slink:XrInstance was lost...``."""
    text = str(exc).strip().split(". ")[0].rstrip(".")  # pyopenxr: the spec's description
    name = type(exc).__name__
    return f"{name}: {text}" if text and text != name else name


class RuntimeLostError(Exception):
    """The runtime ended the session (``LOSS_PENDING``, ``EXITING``, instance loss pending)."""


class OpenXRSource(TrackerSource):
    """Headset, controllers and a waist Vive tracker from an OpenXR runtime."""

    def __init__(self, config: OpenXRConfig) -> None:
        self.config = config
        self._samples = LatestSample()
        self._seq = 0
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._analog = AnalogPress(config.analog_press, config.analog_release)
        self._previous: dict[str, ControllerInput] = {}
        self._yaw = HeadYawFilter(config.torso_yaw_time_constant_s, config.waist_below_head_m)
        self._extensions: set[str] = set()
        self._graphics: Literal["headless", "opengl"] = "headless"
        self._profiles: dict[str, str] = {}
        self._state = "closed"
        self._session_state = ""
        self._running = False
        self._ever_ran = False
        self.frames = 0
        self.runtime_losses = 0
        self.reconnects = 0
        self.last_loss = ""

    def open(self) -> None:
        if self._thread is not None:
            return
        xr = import_pyopenxr()
        self._extensions = probe_runtime(xr)
        self._graphics = choose_graphics(self.config.graphics, self._extensions)
        if HTCX_EXTENSION not in self._extensions:
            msg = f"openxr: the runtime lacks {HTCX_EXTENSION}: no waist tracker"
            if self.config.require_waist:
                raise TrackerSourceError(msg + " (require_waist = true)")
            log.warning("%s; torso yaw: %s", msg, self.config.torso_yaw_source)
        self._stop.clear()
        self._ready.clear()
        self._error = None
        self._ever_ran = False
        self._state = "starting"
        self._thread = threading.Thread(target=self._run, args=(xr,), name="openxr", daemon=True)
        self._thread.start()
        if not self._ready.wait(self.config.startup_timeout_s) or self._error is not None:
            err = self._error
            self.close()
            raise TrackerSourceError(
                f"openxr: session not running after {self.config.startup_timeout_s} s "
                f"(headset connected and awake? runtime started?): {err}"
            ) from err

    def read(self, timeout_s: float) -> RawTrackerSample | None:
        return self._samples.read(timeout_s)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            if self._thread.is_alive():
                log.warning("OpenXR frame loop did not stop within 5 s")
        self._thread = None
        self._running = False
        self._state = "closed"

    def status(self) -> dict[str, Any]:
        return {
            "running": self._running and not self._stop.is_set(),
            "state": self._state,
            "session_state": self._session_state,
            "graphics": self._graphics,
            "frames": self.frames,
            "runtime_losses": self.runtime_losses,
            "reconnects": self.reconnects,
            "last_loss": self.last_loss,
            "waist_tracker": HTCX_EXTENSION in self._extensions,
            "profiles": dict(self._profiles),
            "error": str(self._error) if self._error else "",
        }

    # ------------------------------------------------------------------ runtime thread

    def _run(self, xr: ModuleType) -> None:
        lost_at = 0.0
        while not self._stop.is_set():
            try:
                self._session_once(xr, lost_at)
                if self._stop.is_set():
                    break
                raise RuntimeLostError("the session ended")
            except Exception as exc:  # reported through open() / status(), never silent
                if not self._ever_ran:
                    log.exception("OpenXR session failed to start")
                    self._error = exc
                    self._state = f"failed: {exc}"
                    self._ready.set()
                    return
                reason = describe_xr_error(exc)
                if self._running or lost_at == 0.0:
                    self.runtime_losses += 1
                    self.last_loss = reason
                    lost_at = time.monotonic()
                    log.warning(
                        "OpenXR runtime lost (%s): no tracker samples until it is back; "
                        "retrying every %.1f s",
                        reason,
                        self.config.reconnect_interval_s,
                    )
                self._running = False
                self._session_state = ""
                self._state = (
                    f"runtime lost ({reason}); reconnecting every "
                    f"{self.config.reconnect_interval_s:g} s"
                )
                log.debug("OpenXR reconnect attempt failed: %s", reason)
                self._stop.wait(self.config.reconnect_interval_s)
        self._running = False

    def _session_once(self, xr: ModuleType, lost_at: float) -> None:
        """One instance + session, frames until it ends (returns) or fails (raises)."""
        session = _Session(xr, self.config, self._extensions, self._graphics)
        try:
            for display_time in session.frames(self._stop):
                self._session_state = session.state
                snap = session.rig.snapshot(display_time)
                self._profiles = {s: h.profile for s, h in snap.hands.items()}
                self._publish(snap)
                if not self._running:
                    self._running = True
                    self._state = "running"
                    if self._ever_ran:
                        self.reconnects += 1
                        log.warning(
                            "OpenXR session running again after %.1f s (reconnect %d)",
                            time.monotonic() - lost_at,
                            self.reconnects,
                        )
                    else:
                        log.info(
                            "OpenXR session running (%s graphics, %s space)",
                            self._graphics,
                            self.config.reference_space,
                        )
                    self._ever_ran = True
                    self._ready.set()
        finally:
            self._session_state = session.state
            session.destroy()

    def _publish(self, snap: OpenXRSnapshot) -> None:
        self._seq += 1
        sample = sample_from_snapshot(
            snap,
            self._seq,
            self.config.profile_layouts,
            self.config.default_layout,
            self._previous,
            self._analog,
        )
        if (
            "waist" not in sample.poses
            and self.config.torso_yaw_source == "headset_yaw_filtered"
            and "head" in sample.poses
        ):
            waist = self._yaw.update(sample.poses["head"], sample.sensed_ns * 1e-9)
            if waist is not None:
                sample.poses["waist"] = waist
        self._previous = dict(sample.controllers)
        self.frames += 1
        self._samples.put(sample)


class _Session:
    """One OpenXR instance and session: creation, the session state machine (begin on
    ``READY``, end on ``STOPPING``, leave on ``EXITING``/``LOSS_PENDING``) and empty frames.

    Runtime-side; exercised against Monado by ``ci/openxr`` (``./teleop openxr-test``)."""

    def __init__(
        self,
        xr: ModuleType,
        config: OpenXRConfig,
        extensions: set[str],
        graphics: Literal["headless", "opengl"],
    ) -> None:
        self.xr = xr
        self.state = "IDLE"
        self.instance: Any = None
        self.session: Any = None
        self.space: Any = None
        self.action_set: Any = None
        self.rig: _Rig | None = None
        self._gl: Any = None
        self._running = False
        self.headless = graphics == "headless"
        self.headless_period_s = 1.0 / config.headless_rate_hz
        self._to_xr_time: Any = None
        exts = (
            [HEADLESS_EXTENSION, TIMESPEC_EXTENSION]
            if graphics == "headless"
            else [OPENGL_EXTENSION]
        )
        has_waist = HTCX_EXTENSION in extensions
        if has_waist:
            exts.append(HTCX_EXTENSION)
        try:
            self.instance = xr.create_instance(
                xr.InstanceCreateInfo(
                    application_info=xr.ApplicationInfo(
                        application_name=config.app_name, engine_name="astro-teleop"
                    ),
                    enabled_extension_names=exts,
                )
            )
            system = xr.get_system(
                self.instance, xr.SystemGetInfo(form_factor=xr.FormFactor.HEAD_MOUNTED_DISPLAY)
            )
            binding = None
            if graphics == "headless":
                self._to_xr_time = _timespec_converter(xr, self.instance)
            else:
                from xr.utils.gl import OpenGLGraphics
                from xr.utils.gl.glfw_util import GLFWOffscreenContextProvider

                self._gl = OpenGLGraphics(self.instance, system, GLFWOffscreenContextProvider())
                binding = self._gl.graphics_binding.pointer
            self.session = xr.create_session(
                self.instance, xr.SessionCreateInfo(system_id=system, next=binding)
            )
            space_type = (
                xr.ReferenceSpaceType.STAGE
                if config.reference_space == "stage"
                else xr.ReferenceSpaceType.LOCAL
            )
            self.space = xr.create_reference_space(
                self.session, xr.ReferenceSpaceCreateInfo(reference_space_type=space_type)
            )
            self.action_set = xr.create_action_set(
                self.instance,
                xr.ActionSetCreateInfo(
                    action_set_name="astro_teleop",
                    localized_action_set_name="astro-teleop",
                    priority=0,
                ),
            )
            self.rig = _Rig(xr, self, has_waist, config.waist_role)
            xr.attach_session_action_sets(
                self.session,
                xr.SessionActionSetsAttachInfo(
                    count_action_sets=1, action_sets=ctypes.pointer(self.action_set)
                ),
            )
        except BaseException:
            self.destroy()
            raise

    def frames(self, stop: threading.Event) -> Iterator[int]:
        """Yield each frame's predicted display time while the session runs; return when
        ``stop`` is set, raise :class:`RuntimeLostError` when the runtime ends the session."""
        xr = self.xr
        while not stop.is_set():
            self._poll_events()
            if not (self._running and self.state in RUNNING_STATES):
                stop.wait(0.05)  # xrWaitFrame is not allowed yet: throttle
                continue
            if self.headless:
                # Monado's headless sessions have no frame timing: xrWaitFrame returns at once
                # with a zero display time and xrBeginFrame then fails (XR_ERROR_CALL_ORDER_
                # INVALID). Locate at "now" and pace the loop here instead.
                t0 = time.monotonic()
                yield self._to_xr_time(time.clock_gettime_ns(time.CLOCK_MONOTONIC))
                stop.wait(max(0.0, self.headless_period_s - (time.monotonic() - t0)))
                continue
            frame_state = xr.wait_frame(self.session)
            xr.begin_frame(self.session)
            try:
                yield frame_state.predicted_display_time
            finally:
                xr.end_frame(
                    self.session,
                    xr.FrameEndInfo(
                        display_time=frame_state.predicted_display_time,
                        environment_blend_mode=xr.EnvironmentBlendMode.OPAQUE,
                        layer_count=0,
                        layers=None,
                    ),
                )

    def _poll_events(self) -> None:
        xr = self.xr
        while True:
            try:
                event = xr.poll_event(self.instance)
            except xr.EventUnavailable:
                return
            kind = xr.StructureType(event.type)
            if kind == xr.StructureType.EVENT_DATA_INSTANCE_LOSS_PENDING:
                raise RuntimeLostError("instance loss pending")
            if kind == xr.StructureType.EVENT_DATA_INTERACTION_PROFILE_CHANGED:
                if self.rig is not None:
                    self.rig.refresh_profiles()
                continue
            if kind != xr.StructureType.EVENT_DATA_SESSION_STATE_CHANGED:
                continue
            changed = ctypes.cast(
                ctypes.byref(event), ctypes.POINTER(xr.EventDataSessionStateChanged)
            ).contents
            state = xr.SessionState(changed.state)
            log.debug("OpenXR session state %s -> %s", self.state, state.name)
            self.state = state.name
            if state == xr.SessionState.READY:
                xr.begin_session(
                    self.session,
                    xr.SessionBeginInfo(xr.ViewConfigurationType.PRIMARY_STEREO),
                )
                self._running = True
            elif state == xr.SessionState.STOPPING:
                self._running = False
                xr.end_session(self.session)
            elif state in (xr.SessionState.EXITING, xr.SessionState.LOSS_PENDING):
                self._running = False
                raise RuntimeLostError(f"session state {state.name}")

    def destroy(self) -> None:
        """Destroy what was created, newest first; after a lost runtime the calls may fail
        (logged at debug level: the loss itself was already reported)."""
        xr = self.xr
        if self.rig is not None:
            self.rig.destroy()
            self.rig = None
        for what, fn, handle in (
            ("action set", xr.destroy_action_set, self.action_set),
            ("space", xr.destroy_space, self.space),
            ("session", xr.destroy_session, self.session),
        ):
            if handle is not None:
                try:
                    fn(handle)
                except xr.exception.XrException as exc:
                    log.debug("destroying the OpenXR %s failed: %s", what, exc)
        self.action_set = self.space = self.session = None
        if self._gl is not None:
            self._gl.destroy()
            self._gl = None
        if self.instance is not None:
            try:
                xr.destroy_instance(self.instance)
            except xr.exception.XrException as exc:
                log.debug("destroying the OpenXR instance failed: %s", exc)
            self.instance = None


def _timespec_converter(xr: ModuleType, instance: Any) -> Any:
    """``CLOCK_MONOTONIC`` [ns] -> ``XrTime`` through ``xrConvertTimespecTimeToTimeKHR``."""
    from xr.platform.linux import PFN_xrConvertTimespecTimeToTimeKHR, timespec

    fn = ctypes.cast(
        xr.get_instance_proc_addr(instance, "xrConvertTimespecTimeToTimeKHR"),
        PFN_xrConvertTimespecTimeToTimeKHR,
    )

    def convert(monotonic_ns: int) -> int:
        ts = timespec(monotonic_ns // 1_000_000_000, monotonic_ns % 1_000_000_000)
        out = xr.Time()
        result = xr.exception.check_result(fn(instance, ctypes.byref(ts), ctypes.byref(out)))
        if result.is_exception():
            raise result
        return int(out.value)

    return convert


class _Rig:
    """The actions, bindings and spaces of one session (runtime-side: exercised against
    Monado by ``ci/openxr``; the conversion it feeds is unit-tested)."""

    def __init__(self, xr: ModuleType, ctx: _Session, has_waist: bool, waist_role: str) -> None:
        self.xr = xr
        self.ctx = ctx
        inst = ctx.instance
        self.hand_paths = {s: xr.string_to_path(inst, f"/user/hand/{s}") for s in SIDES}
        subpaths = (ctypes.c_uint64 * 2)(*[self.hand_paths[s] for s in SIDES])
        aset = ctx.action_set
        self.actions: dict[str, Any] = {}
        kinds = (
            [(n, xr.ActionType.BOOLEAN_INPUT) for n in BOOL_ACTIONS]
            + [(n, xr.ActionType.FLOAT_INPUT) for n in FLOAT_ACTIONS]
            + [(n, xr.ActionType.VECTOR2F_INPUT) for n in VEC2_ACTIONS]
            + [("grip_pose", xr.ActionType.POSE_INPUT)]
        )
        for name, kind in kinds:
            self.actions[name] = xr.create_action(
                aset,
                xr.ActionCreateInfo(
                    action_name=name,
                    action_type=kind,
                    count_subaction_paths=2,
                    subaction_paths=subpaths,
                    localized_action_name=name.replace("_", " "),
                ),
            )
        for profile, table in BINDINGS.items():
            bindings = []
            for action, inputs in table.items():
                for spec in inputs:
                    sides, _, rel = spec.rpartition(":")
                    for side in [sides] if sides else SIDES:
                        path = xr.string_to_path(inst, f"/user/hand/{side}/input/{rel}")
                        bindings.append(xr.ActionSuggestedBinding(self.actions[action], path))
            self._suggest(profile, bindings)
        self.waist_path = None
        if has_waist:
            self.waist_path = xr.string_to_path(inst, f"/user/vive_tracker_htcx/role/{waist_role}")
            wsub = (ctypes.c_uint64 * 1)(self.waist_path)
            self.actions["waist_pose"] = xr.create_action(
                aset,
                xr.ActionCreateInfo(
                    action_name="waist_pose",
                    action_type=xr.ActionType.POSE_INPUT,
                    count_subaction_paths=1,
                    subaction_paths=wsub,
                    localized_action_name="waist pose",
                ),
            )
            grip = xr.string_to_path(
                inst, f"/user/vive_tracker_htcx/role/{waist_role}/input/grip/pose"
            )
            self._suggest(
                VIVE_TRACKER, [xr.ActionSuggestedBinding(self.actions["waist_pose"], grip)]
            )
        session = ctx.session
        self.spaces: dict[str, Any] = {
            s: xr.create_action_space(
                session,
                xr.ActionSpaceCreateInfo(
                    action=self.actions["grip_pose"], subaction_path=self.hand_paths[s]
                ),
            )
            for s in SIDES
        }
        if self.waist_path is not None:
            self.spaces["waist"] = xr.create_action_space(
                session,
                xr.ActionSpaceCreateInfo(
                    action=self.actions["waist_pose"], subaction_path=self.waist_path
                ),
            )
        self.spaces["head"] = xr.create_reference_space(
            session, xr.ReferenceSpaceCreateInfo(reference_space_type=xr.ReferenceSpaceType.VIEW)
        )
        self.active = xr.ActiveActionSet(aset, 0)
        self.profiles: dict[Side, str] = {s: "" for s in SIDES}
        self._profiles_stale = True

    def refresh_profiles(self) -> None:
        """Read each hand's current interaction profile at the next snapshot (after an
        ``INTERACTION_PROFILE_CHANGED`` event, and at the first one)."""
        self._profiles_stale = True

    def _suggest(self, profile: str, bindings: list[Any]) -> None:
        xr = self.xr
        try:
            xr.suggest_interaction_profile_bindings(
                self.ctx.instance,
                xr.InteractionProfileSuggestedBinding(
                    interaction_profile=xr.string_to_path(self.ctx.instance, profile),
                    count_suggested_bindings=len(bindings),
                    suggested_bindings=(xr.ActionSuggestedBinding * len(bindings))(*bindings),
                ),
            )
        except xr.exception.XrException as exc:
            log.warning("runtime refused the bindings for %s: %s", profile, exc)

    def snapshot(self, display_time: int) -> OpenXRSnapshot:
        xr = self.xr
        session = self.ctx.session
        xr.sync_actions(
            session,
            xr.ActionsSyncInfo(
                count_active_action_sets=1, active_action_sets=ctypes.pointer(self.active)
            ),
        )
        valid = (
            xr.SpaceLocationFlags.POSITION_VALID_BIT | xr.SpaceLocationFlags.ORIENTATION_VALID_BIT
        )
        poses: dict[str, tuple[list[float], list[float]]] = {}
        for name, space in self.spaces.items():
            loc = xr.locate_space(space, self.ctx.space, display_time)
            if (loc.location_flags & valid) == valid:
                p, q = loc.pose.position, loc.pose.orientation
                poses[name] = ([p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
        sensed = now_ns()
        if self._profiles_stale:
            self._profiles_stale = False
            self.profiles = {s: self._profile(self.hand_paths[s]) for s in SIDES}
        hands: dict[Side, HandState] = {}
        for side in SIDES:
            sub = self.hand_paths[side]
            hand = HandState(profile=self.profiles[side])
            for n in BOOL_ACTIONS:
                st = xr.get_action_state_boolean(
                    session, xr.ActionStateGetInfo(self.actions[n], sub)
                )
                if st.is_active:
                    hand.bools[n] = bool(st.current_state)
            for n in FLOAT_ACTIONS:
                st = xr.get_action_state_float(session, xr.ActionStateGetInfo(self.actions[n], sub))
                if st.is_active:
                    hand.floats[n] = float(st.current_state)
            for n in VEC2_ACTIONS:
                st = xr.get_action_state_vector2f(
                    session, xr.ActionStateGetInfo(self.actions[n], sub)
                )
                if st.is_active:
                    hand.vec2[n] = (float(st.current_state.x), float(st.current_state.y))
            hands[side] = hand
        return OpenXRSnapshot(time_ns=sensed, poses=poses, hands=hands)

    def _profile(self, user_path: Any) -> str:
        xr = self.xr
        state = xr.get_current_interaction_profile(self.ctx.session, user_path)
        if not state.interaction_profile:
            return ""
        return xr.path_to_string(self.ctx.instance, state.interaction_profile)

    def destroy(self) -> None:
        for name, space in self.spaces.items():
            try:
                self.xr.destroy_space(space)
            except self.xr.exception.XrException as exc:
                log.debug("destroying the OpenXR %s space failed: %s", name, exc)
        self.spaces.clear()


@register_source("openxr", OpenXRConfig)
def make_openxr_source(config: OpenXRConfig) -> TrackerSource:
    return OpenXRSource(config)
