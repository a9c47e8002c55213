"""The MCAP schema of each astro-teleop message type: a JSON Schema made from its dataclass.

A raw channel's messages are the original msgpack payloads (message encoding ``msgpack``); its
schema is named ``astro_teleop.<Class>.v<SCHEMA_VERSION>`` (``astro_teleop.JointState.v1``),
has schema encoding ``jsonschema`` and describes the msgpack map field by field (msgpack and
JSON share their data model here: maps with string keys, arrays, numbers, strings, booleans;
a ``bytes`` field, msgpack ``bin``, is described as a base64 string),
with ``x-message-type`` and ``x-schema-version``. A reader thus knows what each channel holds
and which codec version wrote it without this package.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from typing import Any, Literal, get_args, get_origin, get_type_hints

from astro_teleop.common.messages import MESSAGE_TYPES, SCHEMA_VERSION

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
SCHEMA_PREFIX = "astro_teleop."


def schema_name(msg_type: str) -> str:
    """``joint_state`` -> ``astro_teleop.JointState.v1``; KeyError for unknown types."""
    return f"{SCHEMA_PREFIX}{MESSAGE_TYPES[msg_type].__name__}.v{SCHEMA_VERSION}"


def _json_type(hint: Any, defs: dict[str, Any]) -> dict[str, Any]:
    if hint is float:
        return {"type": "number"}
    if hint is int:
        return {"type": "integer"}
    if hint is bool:
        return {"type": "boolean"}
    if hint is str:
        return {"type": "string"}
    if hint is bytes:
        # msgpack ``bin`` on the wire; JSON has no bytes, so JSON readers see it as base64.
        return {"type": "string", "contentEncoding": "base64", "x-msgpack": "bin"}
    origin = get_origin(hint)
    if origin is Literal:
        return {"type": "string", "enum": list(get_args(hint))}
    if origin in (typing.Union, types.UnionType):
        return {"anyOf": [_json_type(a, defs) for a in get_args(hint)]}
    if origin is list:
        (item,) = get_args(hint)
        return {"type": "array", "items": _json_type(item, defs)}
    if origin is dict:
        _, value = get_args(hint)
        return {"type": "object", "additionalProperties": _json_type(value, defs)}
    if dataclasses.is_dataclass(hint):
        name = hint.__name__
        if name not in defs:
            defs[name] = {}  # placeholder against recursion
            defs[name] = _object(hint, defs)
        return {"$ref": f"#/$defs/{name}"}
    raise TypeError(f"no JSON Schema for {hint!r}")


def _object(cls: type, defs: dict[str, Any]) -> dict[str, Any]:
    hints = get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    return {
        "type": "object",
        "properties": {name: _json_type(hints[name], defs) for name in fields},
        "required": fields,
        "additionalProperties": False,
    }


def json_schema(msg_type: str) -> dict[str, Any]:
    """The JSON Schema of message type ``msg_type`` as it is on the wire (with ``type`` and
    ``schema`` keys)."""
    cls = MESSAGE_TYPES[msg_type]
    defs: dict[str, Any] = {}
    body = _object(cls, defs)
    body["properties"]["type"] = {"const": msg_type}
    body["properties"]["schema"] = {"const": SCHEMA_VERSION}
    body["required"] = [*body["required"], "type", "schema"]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": schema_name(msg_type),
        "description": (cls.__doc__ or "").strip().splitlines()[0],
        "x-message-type": msg_type,
        "x-schema-version": SCHEMA_VERSION,
        **body,
        "$defs": defs,
    }


def schema_bytes(msg_type: str) -> bytes:
    return json.dumps(json_schema(msg_type), sort_keys=True).encode()
