"""Who may write and read each key: one table, the router's access control made from it.

:data:`KEY_TABLE` is the single source of truth for the key layout's authority: which role may
put each key and which roles may subscribe to it. The README's key table is checked against it
(``tests/test_access.py``), and :func:`router_acl` turns it into the Zenoh ``access_control``
config of a router that serves the deployment's certificates: default deny, then per role
exactly the puts, subscriptions, liveliness tokens and queries the table grants, matched by
certificate common name (:func:`astro_teleop.common.pki.allowed_common_names`).

Roles are the certificates :mod:`astro_teleop.common.pki` issues: ``operator`` (the tracker
gateway), ``ik``, ``bridge``, ``preview`` and ``recorder`` (``record``; ``replay`` runs as
``recorder`` too, which may put nothing but its diagnostics, so a replay cannot drive a secure
robot). Every role may put its own services' ``diagnostics`` and liveliness token and read every
service's; the ``preview`` may put ``trackers`` only when the router enables virtual trackers.

After its session opens, a service asks the router what its role may do
(:func:`require_access`, a query on ``<root>/access/<role>`` that only that role's common names
may send): no answer means the router admits this certificate as nothing (revoked, issued
elsewhere, or of another role), and the service stops with that reason instead of running deaf.
Zenoh drops a refused put silently at the router; a service's :class:`AccessGrant` knows its
role's puts, so a put the router would refuse is not sent but counted
(``acl_refused_put_<key>``) in its diagnostics.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass

import zenoh

from astro_teleop.common.keys import Keys
from astro_teleop.common.pki import ROLES
from astro_teleop.common.startup import StartupError

ROLE_SERVICES: dict[str, tuple[str, ...]] = {
    "operator": ("gateway",),
    "ik": ("ik",),
    "bridge": ("bridge",),
    "preview": ("preview",),
    "recorder": ("recorder", "replay"),
}
"""Role -> the services (diagnostics key, liveliness token) its certificate runs."""
SERVICE_ROLE: dict[str, str] = {s: r for r, services in ROLE_SERVICES.items() for s in services}
COMMAND_ROLE: dict[str, str] = {
    **SERVICE_ROLE,
    "record": "recorder",
    "router": "router",
    "up": "router",
}
"""``astro-teleop`` subcommand -> the certificate ``--certs DIR`` picks for it."""
ACCESS_QUERY_TIMEOUT_S = 3.0


@dataclass(frozen=True)
class KeyAccess:
    """One data key: its path under ``<prefix>/<robot>/``, message and who may put / read it.

    A ``*`` segment is a family of keys, one per name (``camera/*``: ``camera/head``, ...);
    the README shows it as ``<name>``."""

    path: str
    message: str
    put: tuple[str, ...]
    subscribe: tuple[str, ...]
    rate: str


KEY_TABLE: tuple[KeyAccess, ...] = (
    KeyAccess("trackers", "TrackerFrame", ("operator",), ("ik", "preview", "recorder"), "90 Hz"),
    KeyAccess(
        "joint_state",
        "JointState",
        ("bridge",),
        ("ik", "preview", "operator", "recorder"),
        "500 Hz",
    ),
    KeyAccess("joint_command", "JointCommand", ("ik",), ("bridge", "recorder"), "250 Hz"),
    KeyAccess(
        "grasp_command", "GraspCommand", ("ik",), ("bridge", "recorder"), "on change + 10 Hz"
    ),
    KeyAccess("ik/preview", "IkPreview", ("ik",), ("operator", "preview", "recorder"), "30 Hz"),
    KeyAccess(
        "camera/*", "CameraFrame", ("bridge",), ("operator", "preview", "recorder"), "15-30 Hz"
    ),
)
"""The data keys. Besides these, every role puts ``<service>/diagnostics`` and declares the
liveliness token ``alive/<service>`` of its own services, and reads every service's."""
VIRTUAL_TRACKERS_ROLE = "preview"
"""The role that may also put ``trackers`` when the router enables virtual trackers."""

_LIVELINESS_SEEN = ["liveliness_token", "reply"]
_LIVELINESS_WATCH = ["declare_liveliness_subscriber", "liveliness_query"]


def puts(role: str, virtual_trackers: bool = False) -> list[str]:
    """Key paths (under the root) the role may put."""
    out = [k.path for k in KEY_TABLE if role in k.put]
    if virtual_trackers and role == VIRTUAL_TRACKERS_ROLE:
        out.append("trackers")
    return out + [f"{s}/diagnostics" for s in ROLE_SERVICES.get(role, ())]


def subscriptions(role: str) -> list[str]:
    """Key expressions (under the root) the role may subscribe to."""
    if role == "recorder":
        return ["**"]  # a recording holds every key of the robot
    return [k.path for k in KEY_TABLE if role in k.subscribe] + ["*/diagnostics"]


def router_acl(
    keys: Keys, common_names: dict[str, list[str]], virtual_trackers: bool = False
) -> dict[str, object]:
    """The Zenoh ``access_control`` config of the router: default deny, then per role exactly
    what :data:`KEY_TABLE` grants, to the certificates ``common_names`` (role -> names).

    Flows are from the router's side: ``ingress`` is what a client sends, ``egress`` what the
    router forwards to it. A role absent from ``common_names`` gets nothing.
    """
    root = keys.root

    def under(paths: Iterable[str]) -> list[str]:
        return [f"{root}/{p}" for p in paths]

    rules: list[dict[str, object]] = []
    subjects: list[dict[str, object]] = []
    policies: list[dict[str, object]] = []
    for role in ROLES:
        names = sorted(common_names.get(role, []))
        if not names:
            continue
        own_puts = under(puts(role, virtual_trackers))
        reads = under(subscriptions(role))
        grants = [
            ("put", ["put"], "ingress", own_puts),
            # Its publishers learn where the subscribers are, or they send nothing (Zenoh
            # filters at the writer). A subscriber's declaration can be wider than the keys it
            # reads (``*/diagnostics``, the recorder's ``**``), and a rule matches only keys it
            # includes: every declaration under the root goes to everyone.
            ("learn", ["declare_subscriber"], "egress", under(["**"])),
            ("subscribe", ["declare_subscriber"], "ingress", reads),
            ("deliver", ["put"], "egress", reads),
            (
                "token",
                ["liveliness_token"],
                "ingress",
                under(f"alive/{s}" for s in ROLE_SERVICES[role]),
            ),
            ("watch", _LIVELINESS_WATCH, "ingress", under(["alive/*"])),
            ("seen", _LIVELINESS_SEEN, "egress", under(["alive/*"])),
            ("ask", ["query"], "ingress", under([f"access/{role}"])),
            ("answer", ["reply"], "egress", under([f"access/{role}"])),
        ]
        ids = []
        for what, messages, flow, key_exprs in grants:
            rule_id = f"{role}:{what}"
            ids.append(rule_id)
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [flow],
                    "messages": messages,
                    "key_exprs": key_exprs,
                }
            )
        subjects.append({"id": role, "cert_common_names": names})
        policies.append({"id": role, "rules": ids, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


@dataclass(frozen=True)
class AccessGrant:
    """What the router's access control lets this process's role do (paths under the root)."""

    role: str
    puts: tuple[str, ...]
    subscriptions: tuple[str, ...]

    def may_put(self, keys: Keys, key: str) -> bool:
        """Whether ``key`` is one of the granted puts (which may hold ``*`` segments)."""
        want = zenoh.KeyExpr(key)
        return any(zenoh.KeyExpr(f"{keys.root}/{p}").includes(want) for p in self.puts)


def serve_access(session: zenoh.Session, keys: Keys, virtual_trackers: bool) -> zenoh.Queryable:
    """On the router: answer ``<root>/access/<role>`` with that role's grant (JSON). Only that
    role's certificates reach it (the ACL's ``ask`` rule); keep the queryable declared."""

    def on_query(query: zenoh.Query) -> None:
        role = str(query.key_expr).rsplit("/", 1)[-1]
        if role not in ROLES:
            return
        grant = {
            "role": role,
            "put": puts(role, virtual_trackers),
            "subscribe": subscriptions(role),
        }
        query.reply(query.key_expr, json.dumps(grant).encode())

    return session.declare_queryable(f"{keys.root}/access/*", on_query)


def require_access(
    session: zenoh.Session,
    keys: Keys,
    role: str,
    common_name: str,
    timeout_s: float = ACCESS_QUERY_TIMEOUT_S,
) -> AccessGrant:
    """Ask the router what ``role`` may do; :class:`StartupError` when it admits nothing."""
    for reply in session.get(f"{keys.root}/access/{role}", timeout=timeout_s):
        if reply.ok is None:
            continue
        grant = json.loads(reply.ok.payload.to_bytes())
        return AccessGrant(role, tuple(grant["put"]), tuple(grant["subscribe"]))
    raise StartupError(
        f"the router accepted this certificate (common name {common_name!r}) but its access "
        f"control grants it nothing as role {role!r} on {keys.root}: the certificate was "
        "revoked, is not in the inventory the router was started with (issued by another "
        "certs folder, or the router not restarted since), or belongs to another role"
    )


def readme_table(prefix: str = "<prefix>/<robot>") -> list[str]:
    """The README's key table rows, from :data:`KEY_TABLE` (checked by a test)."""
    rows = ["| key | message | put by | read by | rate |", "|---|---|---|---|---|"]
    for k in KEY_TABLE:
        put = " ".join(f"`{r}`" for r in k.put)
        if k.path == "trackers":
            put += f" (`{VIRTUAL_TRACKERS_ROLE}` with virtual trackers)"
        read = " ".join(f"`{r}`" for r in k.subscribe)
        path = k.path.replace("*", "<name>")
        rows.append(f"| `{prefix}/{path}` | `{k.message}` | {put} | {read} | {k.rate} |")
    rows.append(
        f"| `{prefix}/<service>/diagnostics` | `Diagnostics` | each service, its own | all | 2 Hz |"
    )
    rows.append(
        f"| `{prefix}/alive/<service>` | liveliness token | each service, its own | all "
        "| while running |"
    )
    return rows
