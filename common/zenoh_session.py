"""Zenoh session configuration shared by every service: typed config, CLI flags, opening.

Defaults are safe for a single machine and for containers: multicast scouting is off and every
link is an explicit endpoint. Memory is bounded against outside clients: Zenoh drops any message
larger than ``max_message_bytes`` while reassembling it (before it reaches Python), and shared
memory is off, so no local sender can map its pool into this process. ``config_file`` passes a
full Zenoh JSON5 config through; the typed fields are then applied on top of it, so a flag
always wins over the file. ``tls`` turns on mutual TLS (:mod:`astro_teleop.common.tls`): every
endpoint is then ``tls/`` and a service is a ``client`` of its router, so all traffic passes the
router's access control (peers would link to each other directly, around it).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

from astro_teleop.common.access import KEY_TABLE, SERVICE_ROLE
from astro_teleop.common.config import ConfigError
from astro_teleop.common.keys import Keys
from astro_teleop.common.messages import MAX_MESSAGE_BYTES
from astro_teleop.common.startup import StartupError
from astro_teleop.common.tls import ZenohTls, check_certificate

ZenohMode = Literal["peer", "client", "router"]

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_SECURE_ROUTER_ENDPOINT = "tls/127.0.0.1:7447"
ZENOH_HEADER_ALLOWANCE_BYTES = 64 * 1024
"""Room for Zenoh's own framing (key expression, extensions) above a payload [bytes]."""
DEFAULT_MAX_MESSAGE_BYTES = MAX_MESSAGE_BYTES + ZENOH_HEADER_ALLOWANCE_BYTES
"""Zenoh's cap on a whole message: every payload ``decode()`` accepts fits under it [bytes]."""
ZENOH_BATCH_BYTES = 65_535
"""Zenoh's largest batch: smaller messages are never fragmented, so never capped [bytes]."""
DEFAULT_INGRESS_MAX_RATE_HZ: dict[str, float] = {
    "**/trackers": 1000.0,  # legit: one operator's frames, 90 Hz (a headset: <= 120 Hz)
    "**/grasp_command": 500.0,  # legit: 10 Hz, and at once on change (<= the frame rate)
    "**/ik/preview": 300.0,  # legit: 30 Hz
    # legit: 2 Hz per service; one rule per service (see ZenohConfig.ingress_max_rate_hz)
    **{f"**/{service}/diagnostics": 50.0 for service in SERVICE_ROLE},
}
"""Default :attr:`ZenohConfig.ingress_max_rate_hz` [Hz]: ~10x each key's legit rate, one rule
per key. The 500 Hz ``joint_state`` and the 250..2000 Hz ``joint_command`` are left out: their
publishers may legitimately send two messages within a fraction of a millisecond (a catch-up, a
test), and Zenoh's rate limit would drop the second, newer one."""


def stack_keys(keys: Keys) -> list[str]:
    """Every key the stack puts under ``keys``' root: the data keys, each service's
    diagnostics, and two members of each family (``camera/*``: ``camera/a``, ``camera/b``)."""
    paths = [k.path for k in KEY_TABLE] + [f"{s}/diagnostics" for s in SERVICE_ROLE]
    members = [p.replace("*", name) for p in paths for name in ("a", "b")]
    return [f"{keys.root}/{path}" for path in dict.fromkeys(members)]


INGRESS_RULE_ID = "astro_teleop_ingress_max_rate"
ZENOH_MAX_QUEUE_BATCHES = 64
"""Longest transmission queue allowed per priority [batches]: each batch is up to 64 KiB, per
link and priority, once used."""


@dataclass
class ZenohConfig:
    """How a service joins the Zenoh network.

    Attributes:
        mode: ``peer`` (default; opens even when its router is not up yet and keeps retrying),
            ``client`` (only talks through a router; fails at once if none answers) or
            ``router``.
        connect: endpoints to connect to, e.g. ``["tcp/10.0.0.2:7447"]``.
        listen: endpoints to listen on, e.g. ``["tcp/0.0.0.0:7447"]`` (empty: Zenoh's default,
            an ephemeral port for peers).
        multicast_scouting: discover peers by UDP multicast (off: explicit endpoints only).
        config_file: a Zenoh JSON5 config file used as the base (security settings live there).
        lease_ms: transport lease; a silent peer is declared gone after it [ms].
        connect_retry_max_ms: maximum back-off between reconnection attempts [ms].
        max_message_bytes: Zenoh drops a received message larger than this while reassembling
            its fragments, before it takes memory or reaches Python
            (``transport/link/rx/max_message_size``; Zenoh's default, 1 GiB, let outside
            sessions sending 9 MB messages grow every process for good, see
            ``benchmarks/bench_rss.py``). Default: :data:`MAX_MESSAGE_BYTES` of payload plus
            64 KiB for Zenoh's headers, so every payload ``decode()`` accepts arrives [bytes];
            at least one batch (65 535 B: smaller messages are not fragmented, never capped).
        shared_memory: announce Zenoh's shared-memory transport to local peers
            (``transport/shared_memory/enabled``). Off by default: with it, a process here
            that receives or forwards a large message of a local sender maps that sender's
            pool (16 MiB by default), whatever ``max_message_bytes``, and keeps it mapped
            after the sender left (~17 MB of RSS per sending session). Our messages are a few
            kB and take the network path.
        ingress_max_rate_hz: key expression -> the most messages per second let in on it from
            any one link (Zenoh ``downsampling``, ingress, on ``put``) [Hz]. Each peer or client
            session reaches this process over its own link, so a flooding session is cut to
            this rate in Zenoh, before Python, while the legit publisher, on its own link,
            keeps its full rate. A message arriving sooner than ``1 / rate`` after the last one
            let in on the same link and rule is dropped: keep each rate well above the key's
            legit rate (defaults: ~10x, :data:`DEFAULT_INGRESS_MAX_RATE_HZ`). A flood arrives
            in batches, and one message per batch gets in: ``benchmarks/bench_flood.py``'s
            10 000 msg/s of garbage reached the preview's Python ~5x less often. A table given
            here replaces the defaults; empty: no limit.
            A rule may match at most one of the stack's keys (:func:`stack_keys`, checked
            under the default root): Zenoh keeps one budget per rule and link, shared by every key
            the rule matches, and through a router (client mode) every publisher arrives on
            the same link. A ``**/diagnostics`` rule dropped every IK diagnostics message that
            came within 20 ms after the bridge's: both are 2 Hz timers, so a subscriber to
            ``*/diagnostics`` lost one service for as long as their phases stayed that close
            (a whole run). Two robots' stacks sharing one router link share a ``**/`` rule's
            budget the same way: give them rules under their own roots.
        tx_queue_batches: batches each priority's transmission queue holds per link
            (``transport/link/tx/queue/size``, every priority). Zenoh's default, 2, drops a
            put when two express messages still wait for the link after 1 ms
            (``wait_before_drop``): with a core busy, a starved Zenoh thread lost 1.4 % of the
            IK's commands and 0.3 % of the bridge's states, to every subscriber. A longer queue
            delays them by the stall instead (each batch is allocated only when used) [count].
        tls: this process's certificate for mutual TLS (``[zenoh.tls]``; ``--certs DIR``).
            Set: the mode must be ``client`` or ``router`` and every endpoint ``tls/``.
    """

    mode: ZenohMode = "peer"
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER_ENDPOINT])
    listen: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    config_file: str = ""
    lease_ms: int = 2000
    connect_retry_max_ms: int = 500
    max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES
    shared_memory: bool = False
    ingress_max_rate_hz: dict[str, float] = field(
        default_factory=lambda: dict(DEFAULT_INGRESS_MAX_RATE_HZ)
    )
    tx_queue_batches: int = 16
    tls: ZenohTls = field(default_factory=ZenohTls)

    def __post_init__(self) -> None:
        if self.tls.enabled:
            self._check_secure_links()
        if not 1 <= self.tx_queue_batches <= ZENOH_MAX_QUEUE_BATCHES:
            raise ConfigError(
                "tx_queue_batches",
                f"must be in 1..{ZENOH_MAX_QUEUE_BATCHES}, got {self.tx_queue_batches}",
            )
        if self.max_message_bytes < ZENOH_BATCH_BYTES:
            raise ConfigError(
                "max_message_bytes",
                f"must be >= {ZENOH_BATCH_BYTES} (one Zenoh batch; smaller messages are never "
                f"fragmented, so a lower cap would not apply), got {self.max_message_bytes}",
            )
        for key, rate_hz in self.ingress_max_rate_hz.items():
            name = f"ingress_max_rate_hz.{key}"
            if not rate_hz > 0.0:  # also NaN
                raise ConfigError(name, f"must be > 0 Hz, got {rate_hz}")
            try:
                rule = zenoh.KeyExpr(key)
            except zenoh.ZError as exc:
                reason = str(exc).split(" at /")[0]
                raise ConfigError(name, f"not a Zenoh key expression: {reason}") from None
            matched = [k for k in stack_keys(Keys()) if rule.intersects(zenoh.KeyExpr(k))]
            if len(matched) > 1:
                example = matched[0].replace(Keys().root, "**", 1)
                raise ConfigError(
                    name,
                    f"matches {len(matched)} keys ({', '.join(matched)}): Zenoh keeps one "
                    "budget per rule and link, so through a router one key's messages crowd "
                    f"the others' out; give one rule per key, e.g. {example!r}",
                )

    def _check_secure_links(self) -> None:
        if self.mode == "peer":
            raise ConfigError(
                "mode",
                "with TLS a service must be a 'client' of its router (or the 'router'): peers "
                "open direct links to each other, around the router's access control",
            )
        for name in ("connect", "listen"):
            for endpoint in getattr(self, name):
                if not endpoint.startswith("tls/"):
                    raise ConfigError(
                        name,
                        f"{endpoint!r} is not a tls/ endpoint: with TLS every link is "
                        f"mutual TLS, plain tcp/ is refused (e.g. "
                        f"{'tls/' + endpoint.split('/', 1)[-1]!r})",
                    )


def build_zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """Turn a :class:`ZenohConfig` into a ``zenoh.Config``."""
    conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.listen:
        # An explicit empty list would stop a peer from accepting the direct links that gossip
        # sets up between peers, which silently breaks peer-to-peer delivery: keep Zenoh's
        # default (an ephemeral port) unless endpoints are given.
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("transport/link/tx/lease", json.dumps(cfg.lease_ms))
    retry = {
        "period_init_ms": 100,
        "period_max_ms": cfg.connect_retry_max_ms,
        "period_increase_factor": 2,
    }
    conf.insert_json5("connect/retry", json.dumps(retry))
    conf.insert_json5("transport/link/rx/max_message_size", json.dumps(cfg.max_message_bytes))
    sizes = json.loads(conf.get_json("transport/link/tx/queue/size"))
    conf.insert_json5(
        "transport/link/tx/queue/size",
        json.dumps(dict.fromkeys(sizes, cfg.tx_queue_batches)),
    )
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(cfg.shared_memory))
    if cfg.tls.enabled:
        tls = cfg.tls.zenoh_json(listen=bool(cfg.listen))
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    if cfg.ingress_max_rate_hz:
        rules = [{"key_expr": k, "freq": r} for k, r in cfg.ingress_max_rate_hz.items()]
        own = {"id": INGRESS_RULE_ID, "flows": ["ingress"], "messages": ["put"], "rules": rules}
        kept = [d for d in json.loads(conf.get_json("downsampling")) if d.get("id") != own["id"]]
        conf.insert_json5("downsampling", json.dumps([*kept, own]))
    return conf


def open_session(
    cfg: ZenohConfig, access_control: dict[str, object] | None = None
) -> zenoh.Session:
    """Open a Zenoh session; use it as ``with open_session(cfg) as session:``.

    ``access_control``: a router's Zenoh ``access_control`` table
    (:func:`astro_teleop.common.access.router_acl`).

    Raises :class:`StartupError` (one line) when it cannot: a listen endpoint another process
    holds (a second stack on the same port must fail, never join the first one), or a client
    that no router accepts.
    """
    who = check_certificate(cfg.tls) if cfg.tls.enabled else ""
    conf = build_zenoh_config(cfg)
    if access_control is not None:
        conf.insert_json5("access_control", json.dumps(access_control))
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        text = str(exc)
        if who and "Unable to connect" in text:
            raise StartupError(
                f"the router at {', '.join(cfg.connect)} did not accept a mutual-TLS session "
                f"with certificate {cfg.tls.cert_file} (common name {who!r}, checked here: "
                f"issued by {cfg.tls.ca_file}, in date, key matches): the router is down, "
                "trusts another CA, or its certificate is not issued by this CA or not for "
                "that address"
            ) from None
        if "Address already in use" in text:
            raise StartupError(
                f"Zenoh listen endpoint {', '.join(cfg.listen)} is already in use: another "
                "astro-teleop stack or Zenoh router runs there; stop it or choose another "
                "port (--port, --listen)"
            ) from None
        raise StartupError(
            f"cannot open the Zenoh session (mode {cfg.mode}, connect "
            f"{', '.join(cfg.connect) or '-'}, listen {', '.join(cfg.listen) or '-'}): "
            f"{text.split(' at /')[0]}"
        ) from None


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """The Zenoh flags every astro-teleop command shares."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh session mode")
    g.add_argument(
        "--connect",
        "-e",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447",
    )
    g.add_argument(
        "--listen",
        "-l",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447",
    )
    g.add_argument(
        "--zenoh-config",
        metavar="JSON5",
        type=Path,
        help="Zenoh JSON5 config file (TLS, access control, ...) used as the base",
    )
    g.add_argument(
        "--certs",
        metavar="DIR",
        type=Path,
        help="mutual TLS with the certificates in DIR (astro-teleop certs --zenoh): ca.pem and "
        "zenoh/<role>.pem; the session is then a client of its router over tls/ (default "
        f"{DEFAULT_SECURE_ROUTER_ENDPOINT})",
    )
    g.add_argument(
        "--cert-role",
        metavar="ROLE",
        help="which certificate of --certs to present (default: this command's role)",
    )
    g.add_argument(
        "--multicast-scouting",
        action="store_true",
        default=None,
        help="enable UDP multicast discovery (off by default)",
    )


def zenoh_overrides(args: argparse.Namespace) -> dict[str, object]:
    """The ``[zenoh]`` table the shared flags override (only flags actually given)."""
    out: dict[str, object] = {}
    if getattr(args, "mode", None):
        out["mode"] = args.mode
    if getattr(args, "connect", None):
        out["connect"] = list(args.connect)
    if getattr(args, "listen", None):
        out["listen"] = list(args.listen)
    if getattr(args, "zenoh_config", None):
        out["config_file"] = str(args.zenoh_config)
    if getattr(args, "multicast_scouting", None):
        out["multicast_scouting"] = True
    certs = getattr(args, "certs", None)
    if certs:
        out |= _secure_overrides(args, Path(certs), out)
    return out


def _secure_overrides(
    args: argparse.Namespace, certs: Path, given: dict[str, object]
) -> dict[str, object]:
    """``--certs DIR``: this command's certificate, client mode, tls/ endpoints by default."""
    from astro_teleop.common.access import COMMAND_ROLE, SERVICE_ROLE
    from astro_teleop.common.pki import ROLES, role_files

    command = getattr(args, "command", "")
    role = getattr(args, "cert_role", None) or COMMAND_ROLE.get(command, "")
    if not role and command == "health":  # the checked container's own certificate
        role = SERVICE_ROLE.get(getattr(args, "service", ""), "router")
    if role not in (*ROLES, "router"):
        raise ConfigError(
            "--cert-role", f"{role!r} is not a role; choose one of {', '.join([*ROLES, 'router'])}"
        )
    files = role_files(certs, role)
    out: dict[str, object] = {
        "tls": {"ca_file": str(files.ca), "cert_file": str(files.cert), "key_file": str(files.key)}
    }
    if role == "router":
        if "listen" not in given:
            out["listen"] = [DEFAULT_SECURE_ROUTER_ENDPOINT]
    else:
        if "mode" not in given:
            out["mode"] = "client"
        if "connect" not in given:
            out["connect"] = [DEFAULT_SECURE_ROUTER_ENDPOINT]
        if "listen" not in given:
            out["listen"] = []  # a client listens nowhere: no path around the router
    return out
