"""Why a service cannot start, said in one line: the one error the CLI reports without a traceback.

Raised for conditions outside the program (a port another process holds, a router that refuses
the session), never for bugs. The CLI prints ``astro-teleop <command>: <message>`` and exits 1.
"""

from __future__ import annotations

import socket


class StartupError(RuntimeError):
    """A service cannot start; ``str(exc)`` is the whole explanation, one line."""


def require_free_tcp_port(host: str, port: int, what: str) -> None:
    """Raise :class:`StartupError` if a TCP listener already holds ``host:port``.

    A process that silently moved to the next free port (or joined whatever answers there)
    would leave the operator looking at someone else's robot.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is not "in use"
        try:
            s.bind((host, port))
        except OSError as exc:
            raise StartupError(
                f"{what} port {host}:{port} is already in use ({exc.strerror}); is another "
                "astro-teleop stack running? Stop it or choose another port"
            ) from None
