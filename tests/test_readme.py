"""The README documents every message field, and its test command is the one CI runs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from astro_teleop.common import messages as m

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _records() -> set[type]:
    seen: set[type] = set()
    todo = list(m.MESSAGE_TYPES.values())
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        seen.add(cls)
        for f in dataclasses.fields(cls):
            for t in (
                m.Header,
                m.Pose,
                m.TrackerPose,
                m.ControllerInput,
                m.GraspIntent,
                m.GraspState,
                m.OperatorState,
                m.PairDistance,
                m.TaskTarget,
                m.StageLatency,
            ):
                if t.__name__ in str(f.type):
                    todo.append(t)
    return seen


def test_readme_documents_every_message_type_and_field() -> None:
    missing = []
    for cls in _records():
        if f"`{cls.__name__}`" not in README:
            missing.append(cls.__name__)
        missing += [
            f"{cls.__name__}.{f.name}"
            for f in dataclasses.fields(cls)
            if f"`{f.name}`" not in README
        ]
    for tag in m.MESSAGE_TYPES:
        if f"`{tag}`" not in README:
            missing.append(f"type tag {tag}")
    assert not missing, f"README lacks: {missing}"
    assert f"currently `{m.SCHEMA_VERSION}`" in README


def test_ci_runs_the_readme_test_command() -> None:
    assert "./teleop test" in README
    assert "./teleop test" in (ROOT / ".ci" / "run").read_text()
