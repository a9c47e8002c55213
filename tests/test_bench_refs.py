"""The IK benchmark's reference harness (``benchmarks/ik_refs``), without the heavy venvs.

* the protocol: every message round-trips bit for bit, malformed input is rejected with the
  reason;
* a real worker (our own IK, ``ours_worker``) through the same protocol as the references:
  20 steps in a warm block and 20 in lock-step give the same trajectory, it moves, every step
  is timed, a bad request is answered with an error and the worker keeps serving;
* the orchestration: a reference whose venv cannot be built is skipped with its reason, the
  others are run and scored;
* the scorer: a clean trajectory passes, one beyond the position and velocity limits, one in
  contact and failed solves are flagged (against pinocchio's own numbers);
* where a reference's venv is already built on this machine (never built here), its model's
  kinematics and pair distances equal the project's.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from astro_teleop.common.robot_model import RobotModel

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

from bench_ik_vs_pink import reference_targets  # noqa: E402
from ik_refs import compare, protocol  # noqa: E402
from ik_refs.client import WorkerError, start_worker, worker_env  # noqa: E402
from ik_refs.problem import build_problem  # noqa: E402
from ik_refs.protocol import (  # noqa: E402
    Block,
    BlockResult,
    Close,
    Done,
    Error,
    Init,
    Ready,
    Reset,
    Step,
    StepResult,
)
from ik_refs.scorer import Scorer  # noqa: E402
from ik_refs.venvs import SPECS, VenvUnavailableError, _run, ensure_venv  # noqa: E402

DT_S = 0.004
STEPS = 20


@pytest.fixture(scope="module")
def script(ik_astro: RobotModel) -> tuple[np.ndarray, list[str]]:
    """The benchmark's first ``STEPS`` world-frame targets and the task names."""
    return reference_targets(ik_astro, STEPS, DT_S, 6.0)


@pytest.fixture(scope="module")
def problem(ik_astro: RobotModel, script: tuple[np.ndarray, list[str]]) -> protocol.Problem:
    return build_problem(ik_astro, script[1], DT_S)


def test_every_message_round_trips(problem: protocol.Problem) -> None:
    rng = np.random.default_rng(1)
    q = rng.normal(size=problem.nv)
    targets = rng.normal(size=(3, len(problem.tasks), 4, 4))
    messages = [
        Init(problem=problem),
        Ready(solver="x", versions={"a": "1"}, notes=["n"], n_pairs=3),
        Reset(q=q),
        Done(),
        Step(q=q, targets=targets[0]),
        StepResult(q_next=q, step_time_s=1e-4, ok=True),
        Block(q0=q, targets=targets),
        BlockResult(q=targets[:, 0, :2, :].reshape(3, -1), step_times_s=q[:3], ok=q[:3]),
        Close(),
        Error(message="boom"),
    ]
    assert {type(m) for m in messages} == set(protocol.MESSAGE_TYPES.values())
    for message in messages:
        back = protocol.decode(protocol.encode(message))
        assert type(back) is type(message)
        for name in message.__dataclass_fields__:
            a, b = getattr(message, name), getattr(back, name)
            if isinstance(a, np.ndarray):
                assert a.shape == b.shape and np.array_equal(a, b), name  # bit for bit
            else:
                assert a == b, name


def test_decoding_rejects_bad_input() -> None:
    import msgpack

    good = protocol.encode(Reset(q=np.zeros(3)))
    raw = msgpack.unpackb(good)
    cases = {
        "unknown message type": {**raw, "type": "teleport"},
        "protocol version": {**raw, "v": 99},
        "missing fields": {k: v for k, v in raw.items() if k != "q"},
        "unknown fields": {**raw, "extra": 1},
        "do not fit the shape": {**raw, "q": {"shape": [4], "f8": b"\0" * 24}},
    }
    for reason, body in cases.items():
        with pytest.raises(protocol.ProtocolError, match=reason):
            protocol.decode(msgpack.packb(body))
    with pytest.raises(protocol.ProtocolError, match="undecodable"):
        protocol.decode(b"\xc1")


def test_our_ik_through_the_worker_protocol(
    problem: protocol.Problem, script: tuple[np.ndarray, list[str]]
) -> None:
    targets, _ = script
    q0 = np.asarray(problem.q0)
    with start_worker("ours", problem, log=False) as worker:
        ready = worker.ready
        assert ready is not None and ready.solver == "ours"
        assert ready.n_pairs == len(problem.pairs) > 0
        assert ready.versions["pin"] and ready.versions["python"]
        worker.reset(q0)
        block = worker.block(q0, targets)
        assert block.q.shape == (STEPS, problem.nv) and block.ok.all()
        assert (block.step_times_s > 0.0).all()
        worker.reset(q0)
        q, lock = q0.copy(), []
        for k in range(STEPS):
            result = worker.step(q, targets[k])
            assert result.ok and result.step_time_s > 0.0
            q = result.q_next
            lock.append(q)
        # Same solver, same targets, closed loop inside or through the benchmark: same q.
        np.testing.assert_array_equal(np.array(lock), block.q)
        assert np.abs(q - q0).max() > 1e-3  # it moved towards the targets
        with pytest.raises(WorkerError, match="ValueError"):
            worker.step(q, targets[0][:2])  # too few targets: the worker says why
        assert worker.step(q, targets[0]).ok  # and goes on serving
    assert worker.proc.returncode == 0


def test_the_floor_worker_follows_our_trajectory_and_times_only_library_calls(
    problem: protocol.Problem, script: tuple[np.ndarray, list[str]]
) -> None:
    """The floor (``floor_worker``) steps our IK, so its trajectory is ours bit for bit, and
    it times its replay of each step's pinocchio, coal and piqp calls (positive)."""
    targets, _ = script
    q0 = np.asarray(problem.q0)
    with start_worker("ours", problem, log=False) as ours:
        ours.reset(q0)
        expected = ours.block(q0, targets)
    with start_worker("floor", problem, log=False) as floor:
        assert floor.ready is not None and floor.ready.solver == "floor"
        floor.reset(q0)
        block = floor.block(q0, targets)
        np.testing.assert_array_equal(block.q, expected.q)
        assert (block.step_times_s > 0.0).all() and block.ok.all()
        result = floor.step(q0, targets[0])
        assert result.ok and result.step_time_s > 0.0
    assert floor.proc.returncode == 0


def test_comparison_skips_an_unbuildable_reference(
    ik_astro: RobotModel,
    script: tuple[np.ndarray, list[str]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real_start = compare.start_worker

    def start(name: str, problem: protocol.Problem) -> object:
        if name == "placo":
            raise VenvUnavailableError("placo", "pip: no network")
        return real_start(name, problem, log=False)

    monkeypatch.setattr(compare, "start_worker", start)
    targets, names = script
    lines: list[str] = []
    result = compare.run_comparison(
        ik_astro, ["ours", "placo"], targets, names, DT_S, block_steps=7, log=lines.append
    )
    assert [run.name for run in result.runs] == ["ours"]
    assert "no network" in result.skipped["placo"] and "placo" in lines[0]
    run = result.runs[0]
    assert run.lock_score is not None and run.warm_score is not None
    assert run.lock_score.failures == 0 and run.lock_score.max_position_excess_rad == 0.0
    np.testing.assert_array_equal(run.warm_q, run.lock_q)  # blocks of 7: continuity
    table = compare.format_table(result)
    assert table[2].startswith("| ours |") and "1.00x" in table[-1]
    assert any("placo: skipped" in line for line in compare.format_details(result))


def test_scorer_flags_limit_violations_contact_and_failures(
    ik_astro: RobotModel, script: tuple[np.ndarray, list[str]]
) -> None:
    targets, names = script
    robot = ik_astro
    scorer = Scorer(robot, names, DT_S)
    q0 = robot.q_neutral.copy()
    still = np.tile(q0, (STEPS, 1))
    ok = np.ones(STEPS)
    clean = scorer.score(q0, still, targets, ok)
    assert clean.max_position_excess_rad == 0.0 and clean.max_velocity_excess_rad_s == 0.0
    assert clean.failures == 0 and clean.contact_steps == 0 and clean.max_accel_rad_s2 == 0.0
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    palm = data.oMf[robot.frame_id("left_palm")].translation
    expected = np.linalg.norm(palm - targets[0, names.index("left_hand"), :3, 3])
    assert scorer.hand_errors(q0, targets[0])[0] == pytest.approx(expected)

    bad = still.copy()
    j = 3
    bad[5:, j] = robot.q_upper[j] + 0.05  # 50 mrad beyond the upper limit, in one step
    score = scorer.score(q0, bad, targets, ok)
    assert score.max_position_excess_rad == pytest.approx(0.05)
    jump_rad_s = (robot.q_upper[j] + 0.05 - q0[j]) / DT_S
    assert score.max_velocity_excess_rad_s == pytest.approx(jump_rad_s - robot.v_max[j])
    assert score.failures == 0

    shifted = still.copy()
    shifted[:, j] += 0.02  # held 20 mrad off q0: only the first step (from q0) is too fast
    score = scorer.score(q0, shifted, targets, ok)
    assert score.max_velocity_excess_rad_s == pytest.approx(0.02 / DT_S - robot.v_max[j])
    assert score.max_accel_rad_s2 == pytest.approx(0.02 / DT_S**2)  # from rest, then stop

    failed = ok.copy()
    failed[[2, 9]] = 0.0
    assert scorer.score(q0, still, targets, failed).failures == 2

    rng = np.random.default_rng(0)
    for _ in range(2000):  # a posture in contact, drawn within the limits
        q_hit = rng.uniform(robot.q_lower, robot.q_upper)
        d = scorer.distances(q_hit)
        if d.min() < 0.0:
            break
    else:
        pytest.fail("no posture in contact among 2000 samples")
    hit = still.copy()
    hit[7] = q_hit
    score = scorer.score(q0, hit, targets, ok)
    assert score.contact_steps == 1 and score.min_step == 7
    assert score.min_distance_m == pytest.approx(d.min())
    assert score.min_pair == robot.collision_pairs[int(np.argmin(d))]


def test_venv_build_failures_are_reported() -> None:
    with pytest.raises(VenvUnavailableError, match="exited 3"):
        _run([sys.executable, "-c", "import sys; sys.exit(3)"], "fake", 30.0)
    with pytest.raises(KeyError, match="valid choices"):
        ensure_venv("no-such-reference")


_KINEMATICS_PROBE = """
import json, sys
import numpy as np
from ik_refs.protocol import Problem
data = json.load(sys.stdin)
problem = Problem.from_wire(data["problem"])
out = []
if data["solver"] == "placo":
    from ik_refs.placo_worker import PlacoSolver
    s = PlacoSolver(problem)
    for q in data["q"]:
        s.q_full[s.q_index] = q
        s.robot.state.q = s.q_full
        s.robot.update_kinematics()
        out.append({
            "frames": [s.robot.get_T_world_frame(f).tolist() for f in data["frames"]],
            "distances": [d.min_distance for d in s.robot.distances()],
        })
else:
    import mujoco
    from ik_refs.mink_worker import MinkSolver
    s = MinkSolver(problem)
    m, d = s.model, s.configuration.data
    fromto = np.zeros(6)
    for q in data["q"]:
        s.configuration.update(s._to_mujoco(np.array(q)))
        out.append({
            "frames": [
                np.vstack([np.hstack([d.xmat[m.body(f).id].reshape(3, 3),
                                      d.xpos[m.body(f).id][:, None]]), [0, 0, 0, 1]]).tolist()
                for f in data["frames"]
            ],
            "distances": [
                mujoco.mj_geomDistance(m, d, m.geom(a).id, m.geom(b).id, 10.0, fromto)
                for a, b in problem.pairs
            ],
        })
print(json.dumps(out))
"""


@pytest.mark.parametrize("solver", ["placo", "mink"])
def test_reference_model_matches_ours_where_built(
    solver: str, ik_astro: RobotModel, problem: protocol.Problem
) -> None:
    spec = SPECS[solver]
    if not (spec.path / ".astro-teleop-bench-ok").is_file():
        pytest.skip(f"the {solver} venv is not built here ({spec.path}); ./teleop bench builds it")
    robot = ik_astro
    rng = np.random.default_rng(2)
    qs = [rng.uniform(robot.q_lower, robot.q_upper) for _ in range(5)]
    frames = sorted({t.frame for t in problem.tasks})
    request = {
        "problem": problem.to_wire(),
        "solver": solver,
        "q": [q.tolist() for q in qs],
        "frames": frames,
    }
    proc = subprocess.run(
        [str(spec.python), "-c", _KINEMATICS_PROBE],
        input=json.dumps(request),
        capture_output=True,
        text=True,
        env=worker_env(),
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    scorer = Scorer(robot, [t.name for t in problem.tasks], DT_S)
    data = robot.model.createData()
    for q, theirs in zip(qs, json.loads(proc.stdout), strict=True):
        pin.framesForwardKinematics(robot.model, data, q)
        for frame, T in zip(frames, theirs["frames"], strict=True):
            np.testing.assert_allclose(T, data.oMf[robot.frame_id(frame)].homogeneous, atol=1e-9)
        np.testing.assert_allclose(theirs["distances"], scorer.distances(q), atol=1e-9)
