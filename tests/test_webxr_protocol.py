"""The WebXR source's WebSocket protocol, without a browser: real server, real clients."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.typing import Origin

from astro_teleop.common.config import ConfigError, from_mapping
from astro_teleop.services.tracker_gateway.sources.base import (
    RawTrackerSample,
    TrackerSourceError,
)
from astro_teleop.services.tracker_gateway.sources.webxr import (
    CLOSE_NO_HELLO,
    CLOSE_REFUSED,
    CLOSE_TAKEN_OVER,
    CLOSE_UNAUTHORIZED,
    WebXRConfig,
    WebXRSource,
)
from astro_teleop.services.tracker_gateway.sources.webxr_protocol import (
    PoseFrame,
    ProtocolError,
    parse_frame,
)

S = math.sqrt(0.5)


def pose_frame(seq: int, x: float = 0.0, **extra: Any) -> dict[str, Any]:
    t = time.time() * 1e3
    frame = {
        "v": 1,
        "type": "pose",
        "seq": seq,
        "t_ms": t - 2.0,
        "sent_ms": t,
        "rtt_ms": 1.0,
        "poses": {
            "head": {"p": [0.0, 1.6, 0.0], "q": [0.0, 0.0, 0.0, 1.0]},
            "right": {"p": [x, 1.2, -0.4], "q": [S, 0.0, 0.0, S]},
        },
        "inputs": {
            "right": {
                "profiles": ["meta-quest-touch-plus"],
                "mapping": "xr-standard",
                "buttons": [[seq % 2 == 1, True, float(seq % 2)], [False, False, 0.0]],
                "axes": [0.0, 0.0, 0.25, -0.5],
            }
        },
    }
    frame.update(extra)
    return frame


TOKEN = "pytest-session-token-0123456789"
"""The session token of the ``source`` fixture (``[source.options] token``)."""


# --------------------------------------------------------------------------- parsing


def test_valid_pose_frame_parses() -> None:
    frame = parse_frame(json.dumps(pose_frame(3)), 16384)
    assert isinstance(frame, PoseFrame)
    assert frame.seq == 3
    assert frame.inputs["right"].buttons[0] == (True, True, 1.0)
    assert 0 < frame.age_ns() < 5_000_000  # 2 ms on the page + half the 1 ms round trip


def _bad(mutate: Any) -> str:
    f = pose_frame(1)
    mutate(f)
    return json.dumps(f)


@pytest.mark.parametrize(
    ("data", "code"),
    [
        (b"\x93\x01\x02", "malformed"),
        ("{not json", "malformed"),
        ('{"v": 1, "type": "ping", "id": 1, "t_ms": NaN}', "malformed"),
        ("[1, 2]", "malformed"),
        (json.dumps({"v": 2, "type": "hello", "client": "x"}), "bad_version"),
        (json.dumps({"v": 1, "type": "teleport"}), "unknown_type"),
        (_bad(lambda f: f.pop("seq")), "invalid"),
        (_bad(lambda f: f.update(extra=1)), "invalid"),
        (_bad(lambda f: f.update(seq=-1)), "invalid"),
        (_bad(lambda f: f.update(seq=True)), "invalid"),
        (_bad(lambda f: f["poses"].update(waist=f["poses"]["head"])), "invalid"),
        (_bad(lambda f: f["poses"]["head"].update(q=[0, 0, 0, 2])), "invalid"),
        (_bad(lambda f: f["poses"]["head"].update(p=[0, 1e6, 0])), "invalid"),
        (_bad(lambda f: f["poses"]["head"].update(p=[0, 1])), "invalid"),
        (_bad(lambda f: f["poses"]["head"].update(p=[0, "1", 0])), "invalid"),
        (_bad(lambda f: f["inputs"]["right"]["buttons"].append([True, True, 1.5])), "invalid"),
        (_bad(lambda f: f["inputs"]["right"].update(buttons=[[True, True, 1]] * 17)), "invalid"),
        (_bad(lambda f: f["inputs"]["right"].update(axes=[2.0])), "invalid"),
        (_bad(lambda f: f["inputs"].update(middle=f["inputs"]["right"])), "invalid"),
        (_bad(lambda f: f["inputs"]["right"].update(profiles=["x" * 65])), "invalid"),
        (json.dumps({"v": 1, "type": "hello", "client": "x", "takeover": "yes"}), "invalid"),
        (json.dumps({"v": 1, "type": "hello", "client": "x", "token": 12345}), "invalid"),
        (json.dumps({"v": 1, "type": "hello", "client": "x", "token": "t" * 257}), "invalid"),
        ("[" * 100_000 + "]" * 100_000, "oversized"),
        (json.dumps(pose_frame(1, pad="x" * 20000)), "oversized"),
    ],
)
def test_malformed_frames_are_rejected_with_a_code(data: str | bytes, code: str) -> None:
    with pytest.raises(ProtocolError) as err:
        parse_frame(data, 16384)
    assert err.value.code == code


def test_deeply_nested_json_under_the_size_limit_is_malformed_not_a_crash() -> None:
    with pytest.raises(ProtocolError) as err:
        parse_frame("[" * 5000 + "]" * 5000, 16384)
    assert err.value.code in ("malformed", "invalid")


def test_config_names_bad_layout_and_valid_choices() -> None:
    with pytest.raises(ConfigError, match=r"default_layout.*valid layouts: quest_touch"):
        from_mapping(WebXRConfig, {"default_layout": "vive_wand"})
    with pytest.raises(ConfigError, match="torso_yaw_source"):
        from_mapping(WebXRConfig, {"torso_yaw_source": "waist_tracker"})
    with pytest.raises(ConfigError, match="certfile"):
        from_mapping(WebXRConfig, {"certfile": "/tmp/x.pem"})


@pytest.mark.parametrize("token", ["", "short-secret", "with spaces 0123456789", "é" * 20])
def test_config_token_must_be_16_url_safe_characters_and_is_never_echoed(token: str) -> None:
    with pytest.raises(ConfigError, match=r"token.*16\.\.128 URL-safe") as err:
        from_mapping(WebXRConfig, {"token": token})
    assert not token or token not in str(err.value)


def test_a_fresh_token_at_each_start_in_the_operator_url_only() -> None:
    a = WebXRSource(WebXRConfig(host="127.0.0.1", port=0))
    b = WebXRSource(WebXRConfig(host="127.0.0.1", port=0))
    token_a = a.operator_url.split("#token=", 1)[1]
    token_b = b.operator_url.split("#token=", 1)[1]
    assert len(token_a) >= 16 and token_a != token_b
    assert a.operator_url == a.url + "#token=" + token_a
    assert token_a not in json.dumps(a.status()) and token_a not in a.url
    fixed = WebXRConfig(host="127.0.0.1", port=0, token=TOKEN)
    assert WebXRSource(fixed).operator_url.endswith("#token=" + TOKEN)
    assert TOKEN not in repr(fixed)


# --------------------------------------------------------------------------- server


@pytest.fixture
def source(request: pytest.FixtureRequest) -> Iterator[WebXRSource]:
    options = getattr(request, "param", {})
    src = WebXRSource(
        from_mapping(WebXRConfig, {"host": "127.0.0.1", "port": 0, "token": TOKEN, **options})
    )
    with src:
        yield src


def ws_url(src: WebXRSource) -> str:
    return f"ws://127.0.0.1:{src.port}/ws"


def ws_connect(src: WebXRSource, **kwargs: Any) -> connect:
    """A WebSocket client to ``src`` as the page would open it: with the page's ``Origin``."""
    return connect(ws_url(src), origin=Origin(f"http://127.0.0.1:{src.port}"), **kwargs)


async def hello(
    ws: ClientConnection, takeover: bool = False, token: str | None = TOKEN
) -> dict[str, Any]:
    """Say hello (with ``token`` unless None) and return the answer (welcome or refused)."""
    frame: dict[str, Any] = {"v": 1, "type": "hello", "client": "pytest", "takeover": takeover}
    if token is not None:
        frame["token"] = token
    await ws.send(json.dumps(frame))
    return json.loads(await asyncio.wait_for(ws.recv(), 5.0))


async def recv_type(ws: ClientConnection, kind: str, timeout_s: float = 2.0) -> dict[str, Any]:
    """The next frame of type ``kind`` (skipping status pushes etc.)."""
    deadline = time.monotonic() + timeout_s
    while True:
        msg = json.loads(await asyncio.wait_for(ws.recv(), deadline - time.monotonic()))
        if msg["type"] == kind:
            return msg


class Collector(threading.Thread):
    """Reads the source like the gateway does, recording (arrival time, sample)."""

    def __init__(self, src: WebXRSource) -> None:
        super().__init__(daemon=True)
        self.src = src
        self.samples: list[tuple[float, RawTrackerSample]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            s = self.src.read(0.1)
            if s is not None:
                self.samples.append((time.perf_counter(), s))

    def __enter__(self) -> Collector:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.join(2.0)


async def stream(ws: ClientConnection, n: int, rate_hz: float, start_seq: int = 0) -> list[float]:
    """Send ``n`` pose frames at ``rate_hz`` (sleeping to deadlines, like a display loop);
    return when each was sent [s, perf_counter]."""
    t0 = time.perf_counter()
    sent = []
    for k in range(n):
        await ws.send(json.dumps(pose_frame(start_seq + k, x=0.001 * k)))
        sent.append(time.perf_counter())
        delay = t0 + (k + 1) / rate_hz - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
    return sent


def test_a_client_streaming_90hz_for_2s(source: WebXRSource) -> None:
    async def client() -> dict[str, Any]:
        async with ws_connect(source) as ws:
            welcome = await hello(ws)
            sent = await stream(ws, 180, 90.0)
            await ws.send(json.dumps({"v": 1, "type": "ping", "id": 9, "t_ms": 1.5}))
            return {"welcome": welcome, "pong": await recv_type(ws, "pong"), "sent": sent}

    with Collector(source) as col:
        replies = asyncio.run(client())
        deadline = time.monotonic() + 2.0
        while len(col.samples) + source.superseded < 180 and time.monotonic() < deadline:
            time.sleep(0.02)
    assert replies["welcome"]["type"] == "welcome"
    assert replies["pong"]["id"] == 9 and replies["pong"]["t_ms"] == 1.5
    samples = [s for _, s in col.samples]
    times = np.array([t for t, _ in col.samples])
    # Every frame is read or superseded by a newer one (a reader slower than the page: the
    # source keeps the latest); a busy machine only shifts that split.
    assert len(samples) + source.superseded == 180
    assert len(samples) >= 90, f"only {len(samples)} of 180 samples read"
    assert source.status()["rejected"] == {}
    # Delivery keeps the page's pace: samples arrive over the span the page sent them in, at
    # the rate it achieved (measured, not assumed to be 90 Hz).
    sent = replies["sent"]
    sent_rate = (len(sent) - 1) / (sent[-1] - sent[0])
    rate = (len(times) - 1 + source.superseded) / (times[-1] - times[0])
    assert rate == pytest.approx(sent_rate, rel=0.2), (rate, sent_rate)
    seqs = [s.seq for s in samples]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    last = samples[-1]
    # right controller: WebXR (x, 1.2, -0.4), pitched up 90 deg -> z-up (0.4, -x, 1.2), forward up
    np.testing.assert_allclose(last.poses["right"].position_m, [0.4, -0.179, 1.2], atol=2e-3)
    np.testing.assert_allclose(last.poses["right"].orientation_xyzw, [0.0, -S, 0.0, S], atol=1e-9)
    assert "waist" not in last.poses  # torso_yaw_source = hold
    right = last.controllers["right"]
    assert right.layout == "quest_touch"
    assert right.axes["thumbstick_x"] == 0.25 and right.axes["thumbstick_y"] == 0.5
    assert any(s.controllers["right"].buttons["trigger"] for s in samples)
    assert any(not s.controllers["right"].buttons["trigger"] for s in samples)
    now = time.time_ns()
    assert all(now - 5e9 < s.sensed_ns < now for s in samples)


def test_bad_frames_rejected_and_counted_while_the_good_client_stays(source: WebXRSource) -> None:
    bad_frames = [
        "not json",
        json.dumps({"v": 1, "type": "pose"}),
        json.dumps(pose_frame(10_000, pad="x" * 20_000)),  # over max_frame_bytes, under hard cap
        json.dumps(pose_frame(0)),  # seq already used: out of order
    ]

    async def run() -> dict[str, Any]:
        out: dict[str, Any] = {}
        async with ws_connect(source) as good:
            await hello(good)
            await stream(good, 10, 200.0)
            errors = []
            for k, bad in enumerate(bad_frames):
                await good.send(bad)
                errors.append(await recv_type(good, "error"))
                await good.send(json.dumps(pose_frame(100 + k)))
                await asyncio.sleep(0.11)  # past the error-reply rate limit
            out["errors"] = errors
            # A second connection sending a frame over the hard cap is cut (1009);
            # the owner's connection is untouched.
            async with ws_connect(source, max_size=None) as rogue:
                await rogue.send("x" * (source.config.hard_max_frame_bytes + 1))
                try:
                    await asyncio.wait_for(rogue.recv(), 2.0)
                except ConnectionClosed as exc:
                    out["rogue_close"] = exc.rcvd.code if exc.rcvd else None
            await stream(good, 10, 200.0, start_seq=200)
            await good.send(json.dumps({"v": 1, "type": "ping", "id": 1, "t_ms": 0.0}))
            out["pong"] = await recv_type(good, "pong")
        return out

    with Collector(source) as col:
        out = asyncio.run(run())
        time.sleep(0.1)
    assert [e["code"] for e in out["errors"]] == [
        "malformed",
        "invalid",
        "oversized",
        "out_of_order",
    ]
    assert out["rogue_close"] == 1009
    assert out["pong"]["id"] == 1, "the good client's connection was dropped"
    rejected = source.status()["rejected"]
    assert rejected == {"malformed": 1, "invalid": 1, "oversized": 1, "out_of_order": 1}
    seqs_x = {round(s.poses["right"].position_m[1], 6) for _, s in col.samples}
    assert -0.009 in seqs_x, "frames after the rogue client did not arrive"


def test_error_replies_are_rate_limited_but_every_bad_frame_counted(source: WebXRSource) -> None:
    async def run() -> list[dict[str, Any]]:
        async with ws_connect(source) as ws:
            await hello(ws)
            for _ in range(50):
                await ws.send("garbage")
            await asyncio.sleep(0.15)
            await ws.send("garbage")
            errors = []
            with pytest.raises(TimeoutError):
                while True:
                    errors.append(await recv_type(ws, "error", timeout_s=0.3))
            return errors

    errors = asyncio.run(run())
    assert source.status()["rejected"] == {"malformed": 51}
    assert 2 <= len(errors) <= 4
    assert sum(e["count"] for e in errors) == 51


def test_second_client_is_refused_and_the_owner_keeps_streaming(source: WebXRSource) -> None:
    async def run() -> dict[str, Any]:
        async with ws_connect(source) as a:
            await hello(a)
            await stream(a, 5, 100.0)
            async with ws_connect(source) as b:
                refused = await hello(b)
                with pytest.raises(ConnectionClosed) as closed:
                    await asyncio.wait_for(b.recv(), 2.0)
            await stream(a, 5, 100.0, start_seq=5)
            await a.send(json.dumps({"v": 1, "type": "ping", "id": 2, "t_ms": 0.0}))
            return {
                "refused": refused,
                "code": closed.value.rcvd.code,
                "pong": await recv_type(a, "pong"),
                "status": source.status(),
            }

    with Collector(source) as col:
        out = asyncio.run(run())
        time.sleep(0.1)
    assert out["refused"]["type"] == "refused"
    assert "another operator page" in out["refused"]["reason"]
    assert "takeover" in out["refused"]["reason"]
    assert out["code"] == CLOSE_REFUSED
    assert out["pong"]["id"] == 2
    st = out["status"]
    assert st["refused"] == 1 and st["takeovers"] == 0 and st["connected"]
    assert col.samples[-1][1].poses["right"].position_m[1] == pytest.approx(-0.004)


def test_explicit_takeover_is_announced_to_both_pages(source: WebXRSource) -> None:
    async def run() -> dict[str, Any]:
        async with ws_connect(source) as a:
            welcome_a = await hello(a)
            async with ws_connect(source) as b:
                welcome_b = await hello(b, takeover=True)
                taken = await recv_type(a, "taken_over")
                with pytest.raises(ConnectionClosed) as closed:
                    await asyncio.wait_for(a.recv(), 2.0)
                await stream(b, 3, 100.0)
                return {
                    "a": welcome_a,
                    "b": welcome_b,
                    "taken": taken,
                    "code": closed.value.rcvd.code,
                }

    out = asyncio.run(run())
    assert out["b"]["type"] == "welcome"
    assert out["b"]["took_over_from"] and out["b"]["session"] != out["a"]["session"]
    assert out["taken"]["by"]
    assert out["code"] == CLOSE_TAKEN_OVER
    assert source.status()["takeovers"] == 1


@pytest.mark.parametrize("source", [{"allow_takeover": False}], indirect=True)
def test_takeover_can_be_disabled(source: WebXRSource) -> None:
    async def run() -> dict[str, Any]:
        async with ws_connect(source) as a:
            await hello(a)
            async with ws_connect(source) as b:
                return await hello(b, takeover=True)

    out = asyncio.run(run())
    assert out["type"] == "refused" and "disabled" in out["reason"]
    assert source.status()["takeovers"] == 0


@pytest.mark.parametrize("source", [{"hello_timeout_s": 0.3}], indirect=True)
def test_connection_without_hello_is_closed_and_does_not_own(source: WebXRSource) -> None:
    async def run() -> tuple[int, int, dict[str, Any]]:
        async with ws_connect(source) as silent:
            with pytest.raises(ConnectionClosed) as c1:
                await asyncio.wait_for(silent.recv(), 2.0)
        async with ws_connect(source) as early:
            await early.send(json.dumps(pose_frame(0)))
            err = await recv_type(early, "error")
            with pytest.raises(ConnectionClosed) as c2:
                await asyncio.wait_for(early.recv(), 2.0)
        return c1.value.rcvd.code, c2.value.rcvd.code, err

    silent_code, early_code, err = asyncio.run(run())
    assert silent_code == CLOSE_NO_HELLO and early_code == CLOSE_NO_HELLO
    assert "hello" in err["detail"]
    assert not source.status()["connected"]


def test_status_is_pushed_to_the_page_on_change(source: WebXRSource) -> None:
    async def run() -> list[dict[str, Any]]:
        async with ws_connect(source) as ws:
            await hello(ws)
            first = await recv_type(ws, "status")
            t = time.perf_counter()
            source.set_status({"enabled": True, "engaged_sets": ["right_arm"], "latency_ms": 12.5})
            second = await recv_type(ws, "status", timeout_s=1.0)
            return [first, second, {"dt": time.perf_counter() - t}]

    first, second, dt = asyncio.run(run())
    assert first["gateway"] == {}
    assert second["gateway"] == {"enabled": True, "engaged_sets": ["right_arm"], "latency_ms": 12.5}
    assert dt["dt"] < 0.1, "a status change waited for the periodic push"
    with pytest.raises(ValueError, match="JSON"):
        source.set_status({"bad": object()})


@pytest.mark.parametrize(
    "source",
    [{"torso_yaw_source": "headset_yaw_filtered", "torso_yaw_time_constant_s": 0.0}],
    indirect=True,
)
def test_waist_from_headset_yaw_when_configured(source: WebXRSource) -> None:
    async def run() -> None:
        async with ws_connect(source) as ws:
            await hello(ws)
            f = pose_frame(0)
            f["poses"]["head"]["q"] = [0.0, S, 0.0, S]  # turned 90 deg left
            await ws.send(json.dumps(f))
            await asyncio.sleep(0.1)

    with Collector(source) as col:
        asyncio.run(run())
    waist = col.samples[-1][1].poses["waist"]
    np.testing.assert_allclose(waist.orientation_xyzw, [0.0, 0.0, S, S], atol=1e-9)
    np.testing.assert_allclose(waist.position_m, [0.0, 0.0, 1.0], atol=1e-6)


def test_page_is_served_and_nothing_outside_it(source: WebXRSource) -> None:
    base = f"http://127.0.0.1:{source.port}"
    with urllib.request.urlopen(base + "/") as r:
        assert r.headers["Content-Type"].startswith("text/html")
        assert b"app.js" in r.read()
    with urllib.request.urlopen(base + "/app.js") as r:
        assert r.headers["Content-Type"].startswith("text/javascript")
    for path in ("/../sources/webxr.py", "/%2e%2e/sources/webxr.py", "/nope.js"):
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(base + path)
        assert err.value.code == 404
        err.value.close()


def test_cross_origin_websocket_is_refused(source: WebXRSource) -> None:
    async def run() -> None:
        async with connect(ws_url(source), origin=Origin("https://evil.example")):
            pass

    with pytest.raises(InvalidStatus) as err:
        asyncio.run(run())
    assert err.value.response.status_code == 403
    assert b"cross-origin" in err.value.response.body
    assert source.status()["refused_cross_origin"] == 1


def test_websocket_without_origin_is_refused_counted_and_warned_once_a_second(
    source: WebXRSource, caplog: pytest.LogCaptureFixture
) -> None:
    """A client that sends no ``Origin`` (not a browser page: a script on the LAN) is refused
    at the upgrade (403, saying why), every time; the warnings are rate-limited."""
    n = 20

    async def run() -> tuple[list[InvalidStatus], dict[str, Any]]:
        refusals = []
        for _ in range(n):
            try:
                async with connect(ws_url(source)):  # websockets sends no Origin by default
                    pass
            except InvalidStatus as exc:
                refusals.append(exc)
        async with ws_connect(source) as page:  # the gateway still serves the page
            welcome = await hello(page)
        return refusals, welcome

    caplog.set_level(logging.WARNING, logger="astro_teleop.tracker_gateway.webxr")
    t0 = time.monotonic()
    refusals, welcome = asyncio.run(run())
    elapsed_s = time.monotonic() - t0
    assert len(refusals) == n, "a client without Origin got a WebSocket"
    assert {r.response.status_code for r in refusals} == {403}
    body = refusals[0].response.body.decode()
    assert "no Origin header" in body and body.count("\n") == 1
    assert welcome["type"] == "welcome"
    st = source.status()
    assert st["refused_no_origin"] == n and st["refused_cross_origin"] == 0
    warned = [r for r in caplog.records if "no Origin" in r.getMessage()]
    assert 1 <= len(warned) <= elapsed_s / 1.0 + 1, [r.getMessage() for r in warned]


@pytest.mark.parametrize(
    ("token", "code"),
    [
        (None, "token_missing"),
        ("", "token_missing"),
        ("pytest-session-token-0123456780", "token_wrong"),
        ("é" * 20, "token_wrong"),
        ("\ud800", "token_wrong"),  # a lone surrogate: still refused, not a crash
    ],
)
def test_hello_without_the_right_token_is_refused_saying_what_is_missing(
    source: WebXRSource, token: str | None, code: str
) -> None:
    """Even a free session needs the token: the stray client's stream would drive the robot."""

    async def run() -> tuple[dict[str, Any], int]:
        async with ws_connect(source) as ws:
            refused = await hello(ws, token=token)
            with pytest.raises(ConnectionClosed) as closed:
                await asyncio.wait_for(ws.recv(), 5.0)
        return refused, closed.value.rcvd.code if closed.value.rcvd else -1

    refused, close_code = asyncio.run(run())
    assert refused["type"] == "refused" and refused["code"] == code
    assert "session token" in refused["reason"] and "#token=" in refused["reason"]
    assert TOKEN not in json.dumps(refused) and "owner" not in refused
    assert close_code == CLOSE_UNAUTHORIZED
    st = source.status()
    assert st["refused_token"] == 1 and st["refused_takeovers"] == 0
    assert not st["connected"]


def test_takeover_without_the_right_token_is_refused_and_the_owner_keeps_the_session(
    source: WebXRSource,
) -> None:
    async def run() -> dict[str, Any]:
        out: dict[str, Any] = {"refused": [], "codes": []}
        async with ws_connect(source) as owner:
            out["welcome"] = await hello(owner)
            await stream(owner, 5, 100.0)
            for token in (None, "", "not-the-session-token-0000"):
                async with ws_connect(source) as rogue:
                    out["refused"].append(await hello(rogue, takeover=True, token=token))
                    with pytest.raises(ConnectionClosed) as closed:
                        await asyncio.wait_for(rogue.recv(), 5.0)
                    out["codes"].append(closed.value.rcvd.code if closed.value.rcvd else -1)
            out["status"] = source.status()
            await stream(owner, 5, 100.0, start_seq=5)
            await owner.send(json.dumps({"v": 1, "type": "ping", "id": 3, "t_ms": 0.0}))
            out["pong"] = await recv_type(owner, "pong", timeout_s=5.0)  # never a taken_over
        return out

    with Collector(source) as col:
        out = asyncio.run(run())
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not any(
            s.poses["right"].position_m[1] == pytest.approx(-0.004) for _, s in col.samples
        ):
            time.sleep(0.02)
    assert [r["code"] for r in out["refused"]] == ["token_missing", "token_missing", "token_wrong"]
    assert all(r["reason"].startswith("takeover refused") for r in out["refused"])
    assert all(TOKEN not in json.dumps(r) and "owner" not in r for r in out["refused"])
    assert out["codes"] == [CLOSE_UNAUTHORIZED] * 3
    st = out["status"]
    assert st["connected"] and st["session"] == out["welcome"]["session"]
    assert st["refused_takeovers"] == 3 and st["takeovers"] == 0 and st["refused"] == 0
    assert out["pong"]["id"] == 3
    assert any(s.poses["right"].position_m[1] == pytest.approx(-0.004) for _, s in col.samples)


def test_the_operator_url_with_its_token_is_logged_at_any_log_level() -> None:
    """``astro-teleop up`` runs the gateway at WARNING: the URL still shows, token included."""

    class Records(logging.Handler):
        def __init__(self) -> None:
            super().__init__()
            self.messages: list[str] = []

        def emit(self, record: logging.LogRecord) -> None:
            self.messages.append(record.getMessage())

    root = logging.getLogger()
    handler, level = Records(), root.level
    root.addHandler(handler)
    root.setLevel(logging.WARNING)
    try:
        with WebXRSource(WebXRConfig(host="127.0.0.1", port=0)) as src:
            url = src.operator_url
    finally:
        root.removeHandler(handler)
        root.setLevel(level)
    assert "#token=" in url
    assert any(url in m for m in handler.messages), handler.messages


def test_port_in_use_fails_at_open_with_the_reason(source: WebXRSource) -> None:
    other = WebXRSource(WebXRConfig(host="127.0.0.1", port=source.port))
    with pytest.raises(TrackerSourceError, match="cannot listen"):
        other.open()
