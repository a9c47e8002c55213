"""A client of Monado's ``remote`` driver: sets the simulated headset's and controllers' poses
and inputs over TCP, the way ``monado-gui remote`` does.

``P_OVERRIDE_ACTIVE_CONFIG=remote monado-service`` (or ``"active": "remote"`` in
``config_v0.json``, with ``"remote": {"version": 0, "port": N}``) creates a head and two Index
controllers and listens on that port (default 4242). Each packet is one ``struct
r_remote_data`` (``src/xrt/drivers/remote/r_interface.h``, protocol ``mndrmt3``); on connect the
hub first sends its reset packet and its latest one, which :meth:`MonadoRemote.connect` reads to
check the layout before sending anything: Monado 25.0.0 sends them with a zero header (later
versions with ``mndrmt3``), so the check is on the reset values the hub sets (head 1.6 m up,
left controller at x = -0.2 m, both controllers active).

Poses are in Monado's tracking space, OpenXR's axes: y up, -z forward, metres.
"""

from __future__ import annotations

import ctypes
import socket
import time
from dataclasses import dataclass

HEADER = int.from_bytes(b"mndrmt3\0", "little")


class Vec3(ctypes.Structure):
    _fields_ = [("x", ctypes.c_float), ("y", ctypes.c_float), ("z", ctypes.c_float)]


class Quat(ctypes.Structure):
    _fields_ = [(n, ctypes.c_float) for n in ("x", "y", "z", "w")]


class Pose(ctypes.Structure):
    _fields_ = [("orientation", Quat), ("position", Vec3)]


class Fov(ctypes.Structure):
    _fields_ = [
        (n, ctypes.c_float) for n in ("angle_left", "angle_right", "angle_up", "angle_down")
    ]


class View(ctypes.Structure):
    _fields_ = [("fov", Fov), ("pose", Pose), ("_pad", ctypes.c_uint32)]


class Head(ctypes.Structure):
    _fields_ = [
        ("views", View * 2),
        ("center", Pose),
        ("per_view_data_valid", ctypes.c_bool),
        ("_pad", ctypes.c_bool * 3),
    ]


BOOLS = (
    "hand_tracking_active",
    "active",
    "system_click",
    "system_touch",
    "a_click",
    "a_touch",
    "b_click",
    "b_touch",
    "trigger_click",
    "trigger_touch",
    "thumbstick_click",
    "thumbstick_touch",
    "trackpad_touch",
)


class Controller(ctypes.Structure):
    _fields_ = [
        ("pose", Pose),
        ("linear_velocity", Vec3),
        ("angular_velocity", Vec3),
        ("hand_curl", ctypes.c_float * 5),
        ("trigger_value", ctypes.c_float),
        ("squeeze_value", ctypes.c_float),
        ("squeeze_force", ctypes.c_float),
        ("thumbstick", ctypes.c_float * 2),
        ("trackpad_force", ctypes.c_float),
        ("trackpad", ctypes.c_float * 2),
        *[(n, ctypes.c_bool) for n in BOOLS],
        ("_pad", ctypes.c_bool * 3),
    ]


class RemoteData(ctypes.Structure):
    _fields_ = [
        ("header", ctypes.c_uint64),
        ("head", Head),
        ("left", Controller),
        ("right", Controller),
    ]


PACKET_BYTES = ctypes.sizeof(RemoteData)  # 376 for mndrmt3


class RemoteProtocolError(Exception):
    """The hub's packets do not match this layout (another Monado version)."""

    def __init__(self, detail: str) -> None:
        super().__init__(f"Monado remote protocol: {detail} (expected mndrmt3, {PACKET_BYTES} B)")


def set_pose(
    pose: Pose, p: tuple[float, float, float], q: tuple[float, float, float, float]
) -> None:
    pose.position.x, pose.position.y, pose.position.z = p
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q


@dataclass
class MonadoRemote:
    """One connection to the remote hub; :attr:`data` is what the next :meth:`send` sends."""

    port: int
    host: str = "127.0.0.1"

    def __post_init__(self) -> None:
        self.data = RemoteData()
        self.reset = RemoteData()
        self._sock: socket.socket | None = None

    def connect(self, timeout_s: float = 10.0) -> None:
        """Connect (retrying until ``timeout_s``), read and check the hub's two packets."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                sock = socket.create_connection((self.host, self.port), timeout=2.0)
                raw = self._greeting(sock)
                break
            except (OSError, RemoteProtocolError):  # not listening yet, or busy: retry
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        ctypes.memmove(ctypes.addressof(self.reset), bytes(raw[:PACKET_BYTES]), PACKET_BYTES)
        ctypes.memmove(ctypes.addressof(self.data), bytes(raw[PACKET_BYTES:]), PACKET_BYTES)
        rst = self.reset
        if rst.header not in (0, HEADER):
            raise RemoteProtocolError(f"reset packet header {rst.header:#x}")
        got = (rst.head.center.position.y, rst.left.pose.position.x, rst.right.pose.position.x)
        if not (
            abs(got[0] - 1.6) < 1e-6
            and abs(got[1] + 0.2) < 1e-6
            and abs(got[2] - 0.2) < 1e-6
            and rst.left.active
            and rst.right.active
        ):
            raise RemoteProtocolError(f"reset packet (head y, left x, right x) = {got}")
        self._sock = sock

    @staticmethod
    def _greeting(sock: socket.socket) -> bytearray:
        raw = bytearray()
        while len(raw) < 2 * PACKET_BYTES:
            chunk = sock.recv(2 * PACKET_BYTES - len(raw))
            if not chunk:
                sock.close()
                raise RemoteProtocolError(f"the hub closed after {len(raw)} B")
            raw += chunk
        return raw

    def send(self) -> None:
        if self._sock is None:
            raise RuntimeError("MonadoRemote.send before connect")
        self.data.header = HEADER
        self._sock.sendall(bytes(self.data))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
