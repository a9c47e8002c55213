"""The OpenXR tracker source: PC VR (SteamVR, Monado) through pyopenxr.

Tracks the headset, both controllers (Touch, Index, Vive wand bindings) and a Vive tracker on
the waist (``XR_HTCX_vive_tracker_interaction``, role ``/user/vive_tracker_htcx/role/waist``),
and delivers the same :class:`RawTrackerSample` as every source. The per-frame conversion is
the pure :func:`openxr_mapping.sample_from_snapshot` (unit-tested with fixtures); this module
only talks to the runtime: instance, session (OpenGL binding on a hidden GLFW window, as
OpenXR requires a graphics binding; nothing is rendered, frames are submitted empty), action
set and suggested bindings, and one frame loop thread that syncs actions and locates spaces at
each frame's predicted display time.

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
INSTALL_PYOPENXR = "pyopenxr is not installed: pip install 'astro-teleop[openxr]'"
SIDES: tuple[Side, Side] = ("left", "right")


@dataclass
class OpenXRConfig:
    """``[source.options]`` of the ``openxr`` source.

    Attributes:
        app_name: application name shown by the runtime.
        reference_space: ``stage`` (floor-level, the room setup's origin) or ``local``.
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
    """

    app_name: str = "astro-teleop"
    reference_space: Literal["stage", "local"] = "stage"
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
        self._profiles: dict[str, str] = {}
        self.frames = 0

    def open(self) -> None:
        if self._thread is not None:
            return
        xr = import_pyopenxr()
        self._extensions = probe_runtime(xr)
        if OPENGL_EXTENSION not in self._extensions:
            raise TrackerSourceError(
                f"openxr: the runtime lacks {OPENGL_EXTENSION}, needed for a session"
            )
        if HTCX_EXTENSION not in self._extensions:
            msg = f"openxr: the runtime lacks {HTCX_EXTENSION}: no waist tracker"
            if self.config.require_waist:
                raise TrackerSourceError(msg + " (require_waist = true)")
            log.warning("%s; torso yaw: %s", msg, self.config.torso_yaw_source)
        self._stop.clear()
        self._ready.clear()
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

    def status(self) -> dict[str, Any]:
        return {
            "running": self._ready.is_set() and not self._stop.is_set(),
            "frames": self.frames,
            "waist_tracker": HTCX_EXTENSION in self._extensions,
            "profiles": dict(self._profiles),
            "error": str(self._error) if self._error else "",
        }

    # ------------------------------------------------------------------ runtime thread

    def _run(self, xr: ModuleType) -> None:
        try:
            self._frame_loop(xr)
        except Exception as exc:  # reported through open() / status(), never silent
            log.exception("OpenXR frame loop failed")
            self._error = exc
            self._ready.set()

    def _frame_loop(self, xr: ModuleType) -> None:
        from xr.utils.gl import ContextObject
        from xr.utils.gl.glfw_util import GLFWOffscreenContextProvider

        exts = [OPENGL_EXTENSION]
        has_waist = HTCX_EXTENSION in self._extensions
        if has_waist:
            exts.append(HTCX_EXTENSION)
        space_type = (
            xr.ReferenceSpaceType.STAGE
            if self.config.reference_space == "stage"
            else xr.ReferenceSpaceType.LOCAL
        )
        with ContextObject(
            context_provider=GLFWOffscreenContextProvider(),
            instance_create_info=xr.InstanceCreateInfo(
                application_info=xr.ApplicationInfo(
                    application_name=self.config.app_name, engine_name="astro-teleop"
                ),
                enabled_extension_names=exts,
            ),
            reference_space_create_info=xr.ReferenceSpaceCreateInfo(
                reference_space_type=space_type
            ),
        ) as ctx:
            rig = _Rig(xr, ctx, has_waist, self.config.waist_role)
            for frame_state in ctx.frame_loop():
                if self._stop.is_set():
                    break
                snap = rig.snapshot(frame_state.predicted_display_time)
                self._profiles = {s: h.profile for s, h in snap.hands.items()}
                self._publish(snap)
                self._ready.set()
            rig.destroy()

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


class _Rig:
    """The action set, bindings and spaces of one session (runtime-side, not unit-testable
    without a runtime; the conversion it feeds is)."""

    def __init__(self, xr: ModuleType, ctx: Any, has_waist: bool, waist_role: str) -> None:
        self.xr = xr
        self.ctx = ctx
        inst = ctx.instance
        self.hand_paths = {s: xr.string_to_path(inst, f"/user/hand/{s}") for s in SIDES}
        subpaths = (ctypes.c_uint64 * 2)(*[self.hand_paths[s] for s in SIDES])
        aset = ctx.default_action_set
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
        hands: dict[Side, HandState] = {}
        for side in SIDES:
            sub = self.hand_paths[side]
            hand = HandState(profile=self._profile(sub))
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
        for space in self.spaces.values():
            self.xr.destroy_space(space)
        self.spaces.clear()


@register_source("openxr", OpenXRConfig)
def make_openxr_source(config: OpenXRConfig) -> TrackerSource:
    return OpenXRSource(config)
