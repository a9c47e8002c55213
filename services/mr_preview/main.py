"""``astro-teleop preview``: the mixed-reality preview page (viser) in a browser.

Module-level imports stay light (the CLI imports every service's main to build ``--help``);
pinocchio and viser load inside :func:`run`.
"""

from __future__ import annotations

import argparse
import logging

from astro_teleop.common.runtime import add_common_arguments, common_overrides

log = logging.getLogger("astro_teleop.preview")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    g = parser.add_argument_group("preview")
    g.add_argument("--host", help="address the web page is served on (default 127.0.0.1)")
    g.add_argument("--port", type=int, help="web page port (default 8080)")
    g.add_argument("--robot-config", metavar="TOML", help="robot config (default: built-in Astro)")
    g.add_argument(
        "--virtual-trackers",
        action="store_true",
        help="start with the desktop virtual trackers on (drive the stack without a headset)",
    )


def _overrides(args: argparse.Namespace) -> dict[str, object]:
    out: dict[str, object] = dict(common_overrides(args))
    for name in ("host", "port", "robot_config"):
        value = getattr(args, name, None)
        if value is not None:
            out[name] = value
    return out


def run(args: argparse.Namespace) -> int:
    from astro_teleop.common.config import ConfigError, load_toml
    from astro_teleop.common.runtime import setup_logging, shutdown_event
    from astro_teleop.services.mr_preview.config import PreviewConfig

    setup_logging(args.log_level)
    try:
        cfg = load_toml(PreviewConfig, args.config, _overrides(args))
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    from astro_teleop.services.mr_preview.preview import MrPreview  # pinocchio, viser

    preview = MrPreview(cfg)
    with shutdown_event() as stop:
        if args.virtual_trackers:
            _switch_on_virtual_when_ready(preview, stop)
        print(f"astro-teleop preview: open {preview.url}", flush=True)
        preview.run(stop)
    return 0


def _switch_on_virtual_when_ready(preview: object, stop: object) -> None:
    import threading

    from astro_teleop.services.mr_preview.preview import MrPreview

    if not isinstance(preview, MrPreview) or not isinstance(stop, threading.Event):
        raise TypeError("expected an MrPreview and a threading.Event")

    def wait_then_switch() -> None:
        while not stop.is_set():
            if preview.ready.wait(0.2) and preview.view is not None:
                preview.view.set_virtual_on(True)
                return

    threading.Thread(target=wait_then_switch, name="preview-virtual-on", daemon=True).start()
