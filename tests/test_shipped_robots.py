"""Public robots as shipped: Romeo and Baxter from PyPI's ``example-robot-data``, full stack.

Each robot's config (``tests/robots/<robot>/<robot>.toml``) loads the installed URDF, meshes
and (Romeo) SRDF through ``dist://``, unedited; meshes become convex hulls. One
``astro-teleop up --robot-config <toml>`` per robot runs for :data:`RUN_S` with the scripted
operator, and every check shares it:

* the arms move (an arm joint travels more than 0.05 rad while the bridge follows);
* ``joint_state`` (and ``ik/preview``) carry exactly the robot's active joints;
* the output has no traceback and no ERROR line;
* the preview draws the robot in headless Chromium (pixel test, below);
* no pair is ever in contact on the executed trajectory, checked independently
  (:class:`HullChecker`) at every received ``joint_state``.

Pixel test: a second preview, in this process (``client.get_render`` needs the viser
server), joins the running stack and draws the robot where the stack's ``joint_state`` puts
it, in magenta (``solid_rgb``), in headless Chromium (SwiftShader). Count the magenta pixels,
hide the robot (its GUI checkbox), count again: the count must drop to ~0. The stack's own
preview (the shipped DAE visuals, read by trimesh through ``pycollada``) is checked to serve
its page. Romeo is drawn with its shipped visual meshes (108k triangles: 0.9 s a frame
on SwiftShader, measured at load 1.6). Baxter's (409k triangles) took 4.9 s a frame, so the
pixel test draws Baxter's collision geometry as its visuals (24 capsules, 10 boxes, 5 spheres
and the convex hulls of its torso and pedestal meshes, 438 triangles):
``PreviewRobot(visual_model=<a copy of the collision model>)`` with each hull's ``meshPath``
cleared, since the preview draws a geometry that has a ``meshPath`` by loading that file
(the original mesh, not the hull).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import os
import socket
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest
from helpers_browser import HeadlessChromium, chromium_path
from netutil import free_port, peer_config
from stackutil import (
    CLI,
    all_services_alive,
    http_ok,
    interrupt_and_wait,
    observe,
    robot_moves,
    spawn,
)

from astro_teleop.common.robot_model import RobotModel, load_robot, resolve_config_path

ROBOTS_DIR = Path(__file__).resolve().parent / "robots"
ROBOTS = {
    "romeo_upper": ROBOTS_DIR / "romeo_upper" / "romeo_upper.toml",
    "baxter": ROBOTS_DIR / "baxter" / "baxter.toml",
}
DRAW_COLLISION = {"baxter"}
"""Robots the pixel test draws with their collision geometry as visuals (see the module
docstring); the others with their shipped visual meshes."""
RUN_S = 12.0
"""How long each stack runs once the arms move [s]."""
ARM_TRAVEL_RAD = 0.05
RENDER_H, RENDER_W = 180, 240
MAGENTA = (220, 0, 220)
"""The robot's colour in the pixel test: unlike the tracker and target axes (red, green, blue),
the ghost (blue) and the near-contact highlight (red-orange) the stack's messages draw."""


class HullChecker:
    """Signed distances of a robot's pairs, built from the URDF and the TOML alone.

    The model: the URDF with pinocchio (fixed base), the TOML's ``joints.locked`` joints
    (names or patterns, and any free-flyer) removed by ``pinocchio.buildReducedModel`` at
    their ``neutral`` entries; every collision mesh replaced by its convex hull (coal's qhull,
    ``Qt``, built here, not the robot's hull cache), every URDF cylinder read as a capsule
    (``collision.cylinders_as_capsules``, the config's reading of URDF cylinders), other
    primitives as they are.

    The pairs checked: every pair of geometries on two different bodies of that model that
    are not joined by a joint (neither body's joint is the other's parent), minus the pairs
    the config ignores: the ``collision.ignore`` entries (link or geometry names) and the
    ``<disable_collisions>`` entries of the config's SRDF (link names). Nothing else is
    dropped: not the loader's own choices, not the pairs joined by a joint. Romeo: 337 pairs
    (the IK's 337, every pair of bodies not joined by a joint minus the SRDF's 432 and none
    else); Baxter: 663 (the IK checks 700: also 37 pairs across a joint that are apart at
    neutral).
    """

    def __init__(self, robot: RobotModel) -> None:
        cfg = robot.config
        urdf = str(robot.urdf_path)
        full = pin.buildModelFromUrdf(urdf)
        geom = pin.buildGeomFromUrdf(
            full, urdf, pin.COLLISION, package_dirs=[str(p) for p in robot.package_dirs]
        )
        locked, q_ref = [], pin.neutral(full)
        for j in range(1, full.njoints):
            name, jm = full.names[j], full.joints[j]
            if jm.shortname() == "JointModelFreeFlyer" or any(
                fnmatch.fnmatchcase(name, p) for p in cfg.joints.locked
            ):
                locked.append(j)
                if jm.nq == 1:
                    q_ref[jm.idx_q] = cfg.neutral.get(name, 0.0)
        if locked:
            self.model, self.geom = pin.buildReducedModel(full, geom, locked, q_ref)
        else:
            self.model, self.geom = full, geom
        self.data = self.model.createData()
        names = [self.model.names[j] for j in range(1, self.model.njoints)]
        self.order = np.array([robot.joint_names.index(n) for n in names])
        objects = list(self.geom.geometryObjects)
        for obj in objects:
            if isinstance(obj.geometry, coal.BVHModelBase):
                obj.geometry.buildConvexHull(True, "Qt")
                obj.geometry = obj.geometry.convex
            elif cfg.collision.cylinders_as_capsules and isinstance(obj.geometry, coal.Cylinder):
                obj.geometry = coal.Capsule(obj.geometry.radius, 2.0 * obj.geometry.halfLength)
        links = [self.model.frames[o.parentFrame].name for o in objects]
        ignore = [tuple(e[:2]) for e in cfg.collision.ignore]
        if cfg.collision.srdf is not None:
            srdf = resolve_config_path(
                robot.config_path.parent, cfg.collision.srdf, "collision.srdf"
            )
            ignore += [
                (e.get("link1", ""), e.get("link2", ""))
                for e in ET.parse(srdf).getroot().iter("disable_collisions")
            ]

        def hit(name: str, k: int) -> bool:
            return name in (objects[k].name, links[k])

        def ignored(a: int, b: int) -> bool:
            return any((hit(x, a) and hit(y, b)) or (hit(x, b) and hit(y, a)) for x, y in ignore)

        parents = self.model.parents
        self.pairs: list[tuple[str, str]] = []
        for a in range(len(objects)):
            for b in range(a + 1, len(objects)):
                ja, jb = objects[a].parentJoint, objects[b].parentJoint
                if ja == jb or parents[ja] == jb or parents[jb] == ja or ignored(a, b):
                    continue
                self.geom.addCollisionPair(pin.CollisionPair(a, b))
                self.pairs.append((objects[a].name, objects[b].name))
        self.gdata = pin.GeometryData(self.geom)
        for req in self.gdata.distanceRequests:
            req.enable_signed_distance = True

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distance [m] of every checked pair at ``q`` (in ``joint_state`` order)."""
        pin.computeDistances(self.model, self.data, self.geom, self.gdata, q[self.order])
        return np.array([r.min_distance for r in self.gdata.distanceResults])


@dataclasses.dataclass
class PixelCounts:
    shown: int
    hidden: int
    first_render_s: float


def _count_magenta(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    mask = (r > 90) & (b > 90) & (r > g + 60) & (b > g + 60) & (abs(r - b) < 60)
    if img.shape[-1] == 4:
        mask &= img[..., 3] > 0
    return int(mask.sum())


def _wait(cond, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline, ev = time.monotonic() + timeout_s, threading.Event()
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(what)
        ev.wait(0.05)


def _pixel_test(robot: RobotModel, endpoint: str, draw_collision: bool) -> PixelCounts:
    """A preview joins the stack at ``endpoint`` and draws ``robot`` (its visuals, or its
    collision geometry as visuals) in headless Chromium; robot-coloured pixels with the robot
    shown, then hidden."""
    from astro_teleop.services.mr_preview.config import PreviewConfig
    from astro_teleop.services.mr_preview.preview import MrPreview
    from astro_teleop.services.mr_preview.robot import PreviewRobot

    drawn = PreviewRobot.from_robot_model(robot)
    if draw_collision:
        hulls = robot.collision_model.copy()
        for obj in hulls.geometryObjects:
            if isinstance(obj.geometry, coal.ConvexBase):
                obj.meshPath = ""  # else the preview loads the original mesh file, not the hull
        drawn = dataclasses.replace(drawn, visual_model=hulls)
    cfg = PreviewConfig(
        port=free_port(),
        solid_rgb=list(MAGENTA),
        environment_map="none",  # image-based lighting costs ~6 s on SwiftShader
        zenoh=peer_config(endpoint),
    )
    preview = MrPreview(cfg, robot=drawn)
    stop = threading.Event()
    runner = threading.Thread(target=preview.run, args=(stop,), name="pixel-preview")
    runner.start()
    try:
        _wait(lambda: preview.ready.is_set(), 30.0, "pixel-test preview did not start")
        server, view = preview.server, preview.view
        assert server is not None and view is not None
        with HeadlessChromium(preview.url, width=480, height=360) as browser:
            try:
                _wait(lambda: bool(server.get_clients()), 60.0, "the page never connected")
            except AssertionError:
                raise AssertionError(browser.log_tail()) from None
            client = next(iter(server.get_clients().values()))
            # Drawn where the stack's bridge says the robot is.
            _wait(lambda: preview.joint_state.count > 0, 60.0, "no joint_state from the stack")
            view.set_view(client, "third_person")
            view.chk_ghost.value = False
            view.chk_solid.value = True
            t0 = time.monotonic()

            def render_until(ok) -> int:  # type: ignore[no-untyped-def]
                deadline, n = time.monotonic() + 40.0, -1
                threading.Event().wait(0.15)  # preview render tick + viser's send window
                while time.monotonic() < deadline:
                    img = client.get_render(RENDER_H, RENDER_W, transport_format="png", timeout=30)
                    n = _count_magenta(img)
                    if os.environ.get("PREVIEW_TEST_RENDERS"):
                        import PIL.Image

                        out = Path(os.environ["PREVIEW_TEST_RENDERS"]) / f"{time.time():.3f}.png"
                        PIL.Image.fromarray(img).save(out)
                    if ok(n):
                        return n
                return n

            shown = render_until(lambda n: n > 300)
            first_s = time.monotonic() - t0
            view.chk_solid.value = False
            hidden = render_until(lambda n: n < 10)
        return PixelCounts(shown, hidden, first_s)
    finally:
        stop.set()
        runner.join(timeout=10.0)


def _accepts(port: int) -> bool:
    """Something listens on ``127.0.0.1:port``."""
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
    except OSError:
        return False
    return True


def _catch(fn, *args):  # type: ignore[no-untyped-def]
    """``fn(*args)``, or the exception it raised (to hand it from a thread to the test)."""
    try:
        return fn(*args)
    except BaseException as exc:  # handed to the test thread, which re-raises it
        return exc


@pytest.mark.skipif(chromium_path() is None, reason="chromium is not installed")
@pytest.mark.parametrize("name", list(ROBOTS))
def test_shipped_robot_runs_the_full_stack(name: str) -> None:
    """``up --robot-config`` on a public robot for :data:`RUN_S`: the arms move, ``joint_state`` has
    only the active joints, the preview draws the robot, and no pair of the independent
    :class:`HullChecker` (see its docstring for the pairs) is in contact at any received
    ``joint_state``."""
    toml = ROBOTS[name]
    t_start = time.monotonic()
    robot = load_robot(toml)
    checker = HullChecker(robot)
    arm_dofs = sorted(
        {
            int(k)
            for hand in robot.config.hands.values()
            for k in robot.joint_set_dofs(robot.config.tasks[hand.task].joint_set)
        }
    )
    port, web = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = spawn(
        [*CLI, "up", "--port", str(port), "--preview-port", str(web), "--robot-config", str(toml)]
    )
    try:
        with observe(endpoint) as obs:
            # The pixel test starts (browser boot, page load) as soon as the stack's router
            # is up, and runs beside the stack while it moves the robot. Its preview's own
            # liveliness token is also "preview": the stack's is checked by its page below.
            assert obs.wait(lambda: _accepts(port), 30.0), "the stack's router never listened"
            pixel_result: list[PixelCounts | BaseException] = []
            pixel_args = (robot, endpoint, name in DRAW_COLLISION)
            pixel_thread = threading.Thread(
                target=lambda: pixel_result.append(_catch(_pixel_test, *pixel_args)),
                name="pixel-test",
            )
            pixel_thread.start()
            try:
                assert obs.wait(lambda: all_services_alive(obs), 60.0), obs.alive
                t_up = time.monotonic()
                assert obs.wait(lambda: robot_moves(obs), 30.0), "scripted operator never moved"
                t_run = time.monotonic()
                assert obs.wait(lambda: http_ok(f"http://127.0.0.1:{web}/"), 20.0), (
                    "the stack's preview serves no page"
                )
                threading.Event().wait(max(0.0, t_run + RUN_S - time.monotonic()))
                assert all_services_alive(obs), obs.alive
            finally:
                pixel_thread.join(timeout=60.0)
            if isinstance(pixel_result[0], BaseException):
                raise pixel_result[0]
            pixels = pixel_result[0]
            with obs.lock:
                states = list(obs.states)
            preview = obs.preview.latest()
    finally:
        _, out = interrupt_and_wait(proc, timeout_s=10.0)
    t_ran = time.monotonic()

    q = np.array([s.position_rad for s in states])
    follow = np.array([s.position_rad for s in states if s.mode == "following"])
    travel = follow[:, arm_dofs].max(axis=0) - follow[:, arm_dofs].min(axis=0)
    unique = np.unique(q, axis=0)
    minima = np.array([checker.distances(qk).min() for qk in unique])
    worst = int(np.argmin(minima))
    d = checker.distances(unique[worst])
    closest = checker.pairs[int(np.argmin(d))]
    print(
        f"\n{name}: {len(checker.pairs)} pairs checked, {len(states)} joint states "
        f"({len(unique)} distinct), min signed distance {minima[worst] * 1e3:.1f} mm "
        f"({closest[0]} - {closest[1]}); max arm travel {travel.max():.2f} rad; robot pixels "
        f"{pixels.shown} -> {pixels.hidden} hidden (first render {pixels.first_render_s:.1f} s); "
        f"up {t_up - t_start:.1f} s, run {t_ran - t_run:.1f} s, "
        f"check {time.monotonic() - t_ran:.1f} s"
    )
    assert proc.returncode == 0, out[-3000:]
    assert "Traceback" not in out and " ERROR " not in out, out[-3000:]
    assert {tuple(s.names) for s in states} == {tuple(robot.joint_names)}
    assert preview is not None and preview.msg.names == robot.joint_names
    assert travel.max() > ARM_TRAVEL_RAD, dict(
        zip([robot.joint_names[k] for k in arm_dofs], travel.round(3), strict=True)
    )
    assert pixels.shown > 300, f"only {pixels.shown} robot pixels"
    assert pixels.hidden < 10, f"{pixels.hidden} robot pixels with the robot hidden"
    assert minima[worst] >= 0.0, (minima[worst], closest)
