"""``astro-teleop router``: a Zenoh router inside this process (no zenohd binary needed).

For multi-machine setups: run it on the robot-side machine with ``--listen tcp/0.0.0.0:7447``
and point every service at it with ``--connect tcp/<that machine>:7447``.

With ``--certs DIR`` it is the secure router: mutual TLS on ``tls/`` endpoints only, and access
control made from :data:`astro_teleop.common.access.KEY_TABLE` for the certificates in DIR's
inventory (revoked and expired ones excluded; read at start, so restart the router after
``astro-teleop certs --revoke``). It also answers each role's access query.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from astro_teleop.common.config import ConfigError
from astro_teleop.common.runtime import NetworkConfig
from astro_teleop.common.zenoh_session import DEFAULT_ROUTER_ENDPOINT, ZenohConfig

log = logging.getLogger("astro_teleop.router")


def _router_zenoh() -> ZenohConfig:
    return ZenohConfig(mode="router", connect=[], listen=[DEFAULT_ROUTER_ENDPOINT])


@dataclass
class RouterSecurity:
    """The ``[security]`` table of a TLS router.

    Attributes:
        certs_dir: the certificates folder whose inventory (``zenoh/issued.json``) lists the
            common names the access control admits (``--certs`` sets it).
        virtual_trackers: let the ``preview`` role put ``trackers`` (its virtual trackers).
    """

    certs_dir: str = ""
    virtual_trackers: bool = False


@dataclass
class RouterConfig:
    """Router settings: ``[network]`` (whose keys the access control opens), ``[zenoh]`` (mode
    is forced to ``router``) and ``[security]``."""

    network: NetworkConfig = field(default_factory=NetworkConfig)
    zenoh: ZenohConfig = field(default_factory=_router_zenoh)
    security: RouterSecurity = field(default_factory=RouterSecurity)

    def __post_init__(self) -> None:
        if self.zenoh.tls.enabled and not self.security.certs_dir:
            raise ConfigError(
                "security.certs_dir",
                "a TLS router needs the certificates folder whose inventory it admits "
                "(or --certs DIR)",
            )


@contextlib.contextmanager
def open_router(config: RouterConfig) -> Iterator[zenoh.Session]:
    """Open the router session; with TLS, with its access control and access queryable."""
    from astro_teleop.common.access import router_acl, serve_access
    from astro_teleop.common.pki import allowed_common_names
    from astro_teleop.common.zenoh_session import open_session

    acl: dict[str, object] | None = None
    keys = config.network.keys()
    if config.zenoh.tls.enabled:
        names = allowed_common_names(Path(config.security.certs_dir))
        acl = router_acl(keys, names, config.security.virtual_trackers)
        admitted = ", ".join(f"{r}: {len(n)}" for r, n in sorted(names.items())) or "none"
        log.info("access control on %s: certificates admitted per role: %s", keys.root, admitted)
    with open_session(config.zenoh, access_control=acl) as session:
        queryable = serve_access(session, keys, config.security.virtual_trackers) if acl else None
        try:
            yield session
        finally:
            if queryable is not None:
                queryable.undeclare()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from astro_teleop.common.runtime import add_common_arguments

    add_common_arguments(parser)
    parser.add_argument(
        "--virtual-trackers",
        action="store_true",
        default=None,
        help="with --certs: let the preview role put trackers (its virtual trackers)",
    )


def run(args: argparse.Namespace) -> int:
    from astro_teleop.common.config import load_toml
    from astro_teleop.common.runtime import common_overrides, setup_logging, shutdown_event

    setup_logging(args.log_level)
    over = common_overrides(args)
    over.setdefault("zenoh", {})["mode"] = "router"
    security: dict[str, object] = {}
    if args.certs:
        security["certs_dir"] = str(args.certs)
    if args.virtual_trackers:
        security["virtual_trackers"] = True
    if security:
        over["security"] = security
    config = load_toml(RouterConfig, args.config, over)
    with shutdown_event() as stop, open_router(config) as session:
        log.info("Zenoh router %s listening on %s", session.zid(), ", ".join(config.zenoh.listen))
        secure = " (mutual TLS, access control)" if config.zenoh.tls.enabled else ""
        print(f"router listening on {', '.join(config.zenoh.listen)}{secure}", flush=True)
        stop.wait()
    return 0
