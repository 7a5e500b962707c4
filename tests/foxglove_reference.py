"""The Foxglove message definitions as foxglove-sdk ships them, as JSON schemas: the reference
that rig.logs.foxglove_schemas is generated from and checked against.

foxglove-sdk (PyPI) carries each schema as a protobuf FileDescriptorSet
(``foxglove.messages.X.get_schema().data``). This module decodes that descriptor set itself
(the protobuf wire format, no protobuf library) and turns each message into the JSON schema
Foxglove uses for JSON channels: ``google.protobuf.Timestamp``/``Duration`` as ``{sec, nsec}``,
enums as integers (``oneOf`` of ``const``), ``bytes`` as base64 strings, repeated fields as
arrays.

    python tests/foxglove_reference.py    # regenerate rig/logs/foxglove_schemas.py
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path
from typing import Any

#: The Foxglove schemas the rig writes.
NAMES = ("FrameTransforms", "SceneUpdate", "Log")

_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0},
    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_DURATION = {"type": "object", "title": "duration", "properties": {
    "sec": {"type": "integer"},
    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}

# FieldDescriptorProto.Type
_NUMBER = {1, 2}  # double, float
_SIGNED = {3, 5, 15, 16, 17, 18}  # int64, int32, sfixed32, sfixed64, sint32, sint64
_UNSIGNED = {4, 6, 7, 13}  # uint64, fixed64, fixed32, uint32
_BOOL, _STRING, _MESSAGE, _BYTES, _ENUM = 8, 9, 11, 12, 14
_REPEATED = 3


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, pos
        shift += 7


def _fields(buf: bytes) -> dict[int, list[Any]]:
    """One protobuf message's fields: number -> values (ints, or bytes when length-delimited)."""
    out: dict[int, list[Any]] = {}
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        value: Any
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 2:
            n, pos = _varint(buf, pos)
            value, pos = buf[pos:pos + n], pos + n
        elif wire == 1:
            value, pos = buf[pos:pos + 8], pos + 8
        elif wire == 5:
            value, pos = buf[pos:pos + 4], pos + 4
        else:
            raise ValueError(f"protobuf wire type {wire} is not expected in a descriptor")
        out.setdefault(number, []).append(value)
    return out


def _text(f: dict[int, list[Any]], number: int) -> str:
    return bytes(f[number][0]).decode() if number in f else ""


def descriptors(descriptor_set: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
    """Messages and enums of a FileDescriptorSet by full name (".foxglove.Log"):
    message -> [(field name, type, repeated, type name)], enum -> [(value name, number)]."""
    messages: dict[str, Any] = {}
    enums: dict[str, Any] = {}

    def enum(prefix: str, raw: bytes) -> None:
        e = _fields(raw)
        enums[f"{prefix}.{_text(e, 1)}"] = [
            (_text(v, 1), _fields(vr).get(2, [0])[0])
            for vr in e.get(2, []) for v in [_fields(vr)]]

    def message(prefix: str, raw: bytes) -> None:
        m = _fields(raw)
        name = f"{prefix}.{_text(m, 1)}"
        messages[name] = [
            (_text(fd, 1), fd.get(5, [0])[0], fd.get(4, [1])[0] == _REPEATED, _text(fd, 6))
            for fr in m.get(2, []) for fd in [_fields(fr)]]
        for nested in m.get(3, []):
            message(name, nested)
        for e in m.get(4, []):
            enum(name, e)

    for file_raw in _fields(descriptor_set).get(1, []):
        f = _fields(file_raw)
        package = "." + _text(f, 2) if 2 in f else ""
        for raw in f.get(4, []):
            message(package, raw)
        for raw in f.get(5, []):
            enum(package, raw)
    return messages, enums


def json_schema(descriptor_set: bytes, name: str) -> dict[str, Any]:
    """The JSON schema of message ``name`` ("foxglove.Log") from its FileDescriptorSet."""
    messages, enums = descriptors(descriptor_set)

    def of_message(full: str) -> dict[str, Any]:
        if full == ".google.protobuf.Timestamp":
            return json.loads(json.dumps(_TIME))
        if full == ".google.protobuf.Duration":
            return json.loads(json.dumps(_DURATION))
        props = {}
        for field, ftype, repeated, type_name in messages[full]:
            item = of_field(ftype, type_name)
            props[field] = {"type": "array", "items": item} if repeated else item
        return {"title": full[1:], "type": "object", "properties": props}

    def of_field(ftype: int, type_name: str) -> dict[str, Any]:
        if ftype in _NUMBER:
            return {"type": "number"}
        if ftype in _SIGNED:
            return {"type": "integer"}
        if ftype in _UNSIGNED:
            return {"type": "integer", "minimum": 0}
        if ftype == _BOOL:
            return {"type": "boolean"}
        if ftype == _STRING:
            return {"type": "string"}
        if ftype == _BYTES:
            return {"type": "string", "contentEncoding": "base64"}
        if ftype == _ENUM:
            return {"title": type_name[1:], "oneOf": [
                {"title": v, "const": n} for v, n in enums[type_name]]}
        if ftype == _MESSAGE:
            return of_message(type_name)
        raise ValueError(f"protobuf field type {ftype} has no JSON schema here")

    return of_message("." + name)


def sdk_schemas() -> dict[str, dict[str, Any]]:
    """The JSON schemas of :data:`NAMES`, made from foxglove-sdk's own descriptors."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import foxglove.messages as fm
    out = {}
    for short in NAMES:
        schema = getattr(fm, short).get_schema()
        assert schema.name == f"foxglove.{short}" and schema.encoding == "protobuf"
        out[schema.name] = json_schema(bytes(schema.data), schema.name)
    return out


def render(schemas: dict[str, dict[str, Any]]) -> str:
    version = _sdk_version()
    body = json.dumps(schemas, indent=1, sort_keys=False)
    return (
        '"""Foxglove\'s JSON schemas of the messages the rig writes: generated by\n'
        f"tests/foxglove_reference.py from the definitions foxglove-sdk {version} ships\n"
        '(tests/rig/logs/test_foxglove.py checks they still agree). Do not edit."""\n\n'
        "from typing import Any, Final\n\n"
        f"SCHEMAS: Final[dict[str, dict[str, Any]]] = {_py(body)}\n")


def _py(body: str) -> str:
    return body.replace("true", "True").replace("false", "False")


def _sdk_version() -> str:
    from importlib.metadata import version

    return version("foxglove-sdk")


if __name__ == "__main__":
    target = Path(__file__).parents[1] / "rig" / "logs" / "foxglove_schemas.py"
    target.write_text(render(sdk_schemas()))
    print(f"wrote {target}", file=sys.stderr)
