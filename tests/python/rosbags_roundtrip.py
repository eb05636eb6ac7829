#!/usr/bin/env python3
"""Third-party check of dynav's CDR messages and .msg schemas against `rosbags`.

Run by tests/tests/cdr_rosbags.rs as `rosbags_roundtrip.py WORKDIR`. WORKDIR holds
`manifest.json` written by the Rust side:

    {"msg_dir": ".../proto/msg",
     "schemas": {"pkg/msg/Type": "<full schema text>", ...},
     "cases": [{"name": "odometry", "type": "nav_msgs/msg/Odometry", "value": {...}}, ...]}

and, per case, `<name>.rust_le.cdr` / `<name>.rust_be.cdr`: the message encoded by dynav-proto.

This script, with rosbags' own Humble typestore (dynav_msgs registered from the .msg files):
  1. checks every .msg file of proto/msg parses, and that each standard type's fields and
     constants are exactly rosbags' Humble definition;
  2. checks each full schema text: its sections are the type and its dependencies, in the
     order rosbags generates, each defining exactly the Humble (or .msg) type;
  3. per case, deserialises dynav's bytes (LE and BE), compares every field with the expected
     JSON value, re-serialises and asserts byte equality;
  4. per case, builds the message from the JSON value alone, serialises it (LE and BE) into
     `<name>.py_le.cdr` / `<name>.py_be.cdr` for the Rust side to decode.

Errors are collected, written to `report.json` and stderr; the exit code is 1 if any.
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

SEPARATOR = "=" * 80

NUMPY_DTYPES = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}
INT_RANGES = {
    "int8": (-(2**7), 2**7 - 1),
    "uint8": (0, 2**8 - 1),
    "byte": (0, 2**8 - 1),
    "char": (0, 2**8 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1),
    "uint64": (0, 2**64 - 1),
}

errors: list[str] = []


def error(msg: str) -> None:
    errors.append(msg)


# ---------------------------------------------------------------- typestore and .msg files


def load_typestore(msg_dir: Path):
    store = get_typestore(Stores.ROS2_HUMBLE)
    custom = {}
    for path in sorted(msg_dir.glob("*/*.msg")):
        name = f"{path.parent.name}/msg/{path.stem}"
        try:
            parsed = get_types_from_msg(path.read_text(), name)
        except Exception as exc:  # noqa: BLE001 - report, do not crash
            error(f"{path}: rosbags cannot parse it: {exc!r}")
            continue
        if name in store.fielddefs:
            if parsed[name] != store.fielddefs[name]:
                error(
                    f"{path}: differs from ROS 2 Humble's {name}:\n"
                    f"  ours:  {parsed[name]}\n  humble: {store.fielddefs[name]}"
                )
        else:
            custom.update(parsed)
    if custom:
        store.register(custom)
    return store


def check_schema(store, typename: str, text: str) -> None:
    """The schema text must be rosbag2's concatenated form and agree with the typestore."""
    sections: list[tuple[str, list[str]]] = [(typename, [])]
    lines = text.split("\n")
    i = 0
    while i < len(lines):
        line = lines[i]
        if line == SEPARATOR:
            nxt = lines[i + 1] if i + 1 < len(lines) else ""
            if not nxt.startswith("MSG: "):
                error(f"schema {typename}: separator not followed by 'MSG: pkg/Type' but {nxt!r}")
                return
            pkg, _, short = nxt[5:].partition("/")
            sections.append((f"{pkg}/msg/{short}", []))
            i += 2
            continue
        if line.startswith("="):
            error(f"schema {typename}: malformed separator line {line!r}")
        sections[-1][1].append(line)
        i += 1

    names = [name for name, _ in sections]
    if len(set(names)) != len(names):
        error(f"schema {typename}: a dependency appears twice: {names}")
    generated, _ = store.generate_msgdef(typename, ros_version=2)
    expected = [typename] + [
        f"{l[5:].split('/')[0]}/msg/{l[5:].split('/')[1]}"
        for l in generated.split("\n")
        if l.startswith("MSG: ")
    ]
    if names != expected:
        error(f"schema {typename}: sections {names}, rosbags generates {expected}")
    for name, body in sections:
        try:
            parsed = get_types_from_msg("\n".join(body), name)
        except Exception as exc:  # noqa: BLE001
            error(f"schema {typename}: section {name} does not parse: {exc!r}")
            continue
        if parsed.get(name) != store.fielddefs.get(name):
            error(
                f"schema {typename}: section {name} defines {parsed.get(name)}, "
                f"typestore has {store.fielddefs.get(name)}"
            )


# ---------------------------------------------------------------- value comparison


def compare_base(got, exp, typ: str, path: str) -> None:
    if typ == "float32":
        if not isinstance(exp, (int, float)) or isinstance(exp, bool):
            error(f"{path}: expected value {exp!r} is not a number")
        elif np.float32(got).tobytes() != np.float32(exp).tobytes():
            error(f"{path}: float32 {float(np.float32(got))!r} != expected {float(np.float32(exp))!r}")
    elif typ == "float64":
        if not isinstance(exp, (int, float)) or isinstance(exp, bool):
            error(f"{path}: expected value {exp!r} is not a number")
        elif struct.pack("<d", float(got)) != struct.pack("<d", float(exp)):
            error(f"{path}: float64 {float(got)!r} != expected {exp!r}")
    elif typ in INT_RANGES:
        lo, hi = INT_RANGES[typ]
        if not isinstance(exp, int) or isinstance(exp, bool) or not lo <= exp <= hi:
            error(f"{path}: expected value {exp!r} is not a {typ}")
        elif int(got) != exp:
            error(f"{path}: {typ} {int(got)} != expected {exp}")
    elif typ == "bool":
        if not isinstance(exp, bool):
            error(f"{path}: expected value {exp!r} is not a bool")
        elif bool(got) is not exp:
            error(f"{path}: bool {bool(got)} != expected {exp}")
    elif typ in ("string", "wstring"):
        if got != exp:
            error(f"{path}: string {got!r} != expected {exp!r}")
    else:
        error(f"{path}: unsupported base type {typ}")


def compare_desc(store, got, exp, desc, path: str) -> None:
    nodetype, detail = desc
    if nodetype == Nodetype.BASE:
        compare_base(got, exp, detail[0], path)
    elif nodetype == Nodetype.NAME:
        compare_msg(store, got, exp, detail, path)
    elif nodetype in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        subdesc, length = detail
        if not isinstance(exp, list):
            error(f"{path}: expected value is not a list: {exp!r}")
            return
        if nodetype == Nodetype.ARRAY and len(exp) != length:
            error(f"{path}: expected list has {len(exp)} elements, the array type has {length}")
        got_list = got.tolist() if isinstance(got, np.ndarray) else list(got)
        if len(got_list) != len(exp):
            error(f"{path}: {len(got_list)} elements != expected {len(exp)}")
            return
        for i, (g, e) in enumerate(zip(got_list, exp)):
            compare_desc(store, g, e, subdesc, f"{path}[{i}]")
            if len(errors) > 200:  # a broken layout floods: the first errors tell the story
                return
    else:
        error(f"{path}: unsupported node type {nodetype}")


def compare_msg(store, got, exp, typename: str, path: str) -> None:
    if not isinstance(exp, dict):
        error(f"{path}: expected value is not an object: {exp!r}")
        return
    fields = store.fielddefs[typename][1]
    names = [name for name, _ in fields]
    extra = sorted(set(exp) - set(names))
    if extra:
        error(f"{path}: JSON has fields {extra} that {typename} does not define ({names})")
    for name, desc in fields:
        if name not in exp:
            error(f"{path}.{name}: missing from the expected JSON")
            continue
        compare_desc(store, getattr(got, name), exp[name], desc, f"{path}.{name}")


# ---------------------------------------------------------------- building from JSON


def build_desc(store, exp, desc):
    nodetype, detail = desc
    if nodetype == Nodetype.BASE:
        typ = detail[0]
        if typ in ("float32", "float64"):
            return float(exp)
        if typ == "bool":
            return bool(exp)
        if typ in ("string", "wstring"):
            return str(exp)
        return int(exp)
    if nodetype == Nodetype.NAME:
        return build_msg(store, exp, detail)
    subdesc, _ = detail
    if subdesc[0] == Nodetype.BASE and subdesc[1][0] in NUMPY_DTYPES:
        return np.array(exp, dtype=NUMPY_DTYPES[subdesc[1][0]])
    return [build_desc(store, e, subdesc) for e in exp]


def build_msg(store, exp, typename: str):
    fields = store.fielddefs[typename][1]
    kwargs = {name: build_desc(store, exp[name], desc) for name, desc in fields}
    return store.types[typename](**kwargs)


# ---------------------------------------------------------------- main


def first_difference(a: bytes, b: bytes) -> str:
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            return f"first difference at byte {i}: {x:#04x} vs {y:#04x}"
    return f"lengths {len(a)} vs {len(b)}"


def check_case(store, workdir: Path, case: dict) -> None:
    name, typename, value = case["name"], case["type"], case["value"]
    if typename not in store.fielddefs:
        error(f"{name}: rosbags knows no type {typename}")
        return
    for endian, little in (("le", True), ("be", False)):
        where = f"{name} [{typename}, {endian}]"
        raw = (workdir / f"{name}.rust_{endian}.cdr").read_bytes()
        try:
            msg = store.deserialize_cdr(raw, typename)
        except Exception as exc:  # noqa: BLE001
            error(f"{where}: rosbags cannot deserialise dynav's bytes: {exc!r}")
            continue
        compare_msg(store, msg, value, typename, where)
        again = bytes(store.serialize_cdr(msg, typename, little_endian=little))
        if again != raw:
            error(
                f"{where}: rosbags re-serialises {len(again)} bytes, dynav wrote {len(raw)}: "
                + first_difference(again, raw)
            )

        try:
            built = build_msg(store, value, typename)
            ours = bytes(store.serialize_cdr(built, typename, little_endian=little))
        except Exception as exc:  # noqa: BLE001
            error(f"{where}: cannot build/serialise the message from JSON: {exc!r}")
            continue
        (workdir / f"{name}.py_{endian}.cdr").write_bytes(ours)


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    workdir = Path(sys.argv[1])
    manifest = json.loads((workdir / "manifest.json").read_text())
    store = load_typestore(Path(manifest["msg_dir"]))
    for typename, text in sorted(manifest["schemas"].items()):
        try:
            check_schema(store, typename, text)
        except Exception as exc:  # noqa: BLE001
            error(f"schema {typename}: check crashed: {exc!r}")
    for case in manifest["cases"]:
        try:
            check_case(store, workdir, case)
        except Exception as exc:  # noqa: BLE001
            error(f"{case.get('name')}: check crashed: {exc!r}")
    report = {"cases": len(manifest["cases"]), "schemas": len(manifest["schemas"]), "errors": errors}
    (workdir / "report.json").write_text(json.dumps(report, indent=1))
    for e in errors:
        print("ERROR:", e, file=sys.stderr)
    print(f"rosbags checked {report['cases']} cases and {report['schemas']} schemas: {len(errors)} errors")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
