"""JSON Schemas generated from the models, and ``pixart validate``'s file-kind detection."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import orjson

from pixart_cli import io
from pixart_cli.errors import InvalidInput
from pixart_cli.models import artifacts, by_schema_version


def schema_of(stem: str) -> dict[str, Any]:
    """The JSON Schema of one artifact, with a stable ``$id``."""
    model = artifacts()[stem]
    schema = model.model_json_schema(mode="validation")
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"pixart_cli/schemas/{stem}.schema.json", **schema}


def render_all() -> dict[str, bytes]:
    """file name -> bytes of every schema file (deterministic)."""
    out: dict[str, bytes] = {}
    for stem in artifacts():
        out[f"{stem}.schema.json"] = orjson.dumps(
            schema_of(stem), option=orjson.OPT_INDENT_2 | orjson.OPT_SORT_KEYS) + b"\n"
    return out


def write_all(directory: str | os.PathLike[str]) -> list[str]:
    """Write every schema into ``directory``; remove stale ``*.schema.json`` files. Returns names."""
    target = Path(directory)
    target.mkdir(parents=True, exist_ok=True)
    files = render_all()
    for stale in target.glob("*.schema.json"):
        if stale.name not in files:
            stale.unlink()
    for name, data in files.items():
        path = target / name
        if not path.exists() or path.read_bytes() != data:
            io.write_bytes_atomic(path, data)
    return sorted(files)


def detect_and_validate(path: str) -> str:
    """Validate any pipeline file against its schema; returns a one-line description.

    Raises InvalidInput (one line, file and place) when the file is not valid.
    """
    name = io.display_name(path)
    with io.open_input(path) as src, io.gzip_errors(path):   # read once, from one handle: a pipe works
        head = src.stream.readline(8 << 20)
        src.unread(head)
        try:
            obj = orjson.loads(head) if head.lstrip()[:1] == b"{" else None
        except orjson.JSONDecodeError:
            obj = None
        if isinstance(obj, dict) and obj.get("type") == "header":
            from pixart_cli.formats.capture import CaptureStatus, iter_capture_source

            status = CaptureStatus()
            for _ in iter_capture_source(src, status):
                pass
            return f"{name}: valid capture ({status.describe()})"
        data = src.read_all(json_text=True)
    if isinstance(obj, dict) and "schema_version" in obj and data.strip().count(b"\n") >= 1:
        return _validate_json_lines(data, name)
    obj = io.parse_json(data, name)
    if isinstance(obj, dict) and "schema_version" in obj:
        version = obj["schema_version"]
        known_versions = by_schema_version()
        model = known_versions.get(str(version))
        if model is None:  # another major version of a known kind: say which version is expected
            kind = str(version).split("/")[0]
            model = next((m for v, m in known_versions.items() if v.split("/")[0] == kind), None)
        if model is None:
            known = ", ".join(sorted(by_schema_version()))
            raise InvalidInput(f"{name}: schema_version: unknown format {version!r}, expected one of {known}")
        checked = io.validate(model, obj, name)
        if hasattr(checked, "check_plausible"):   # rig.json: pose guesses in degrees, mm, copied
            checked.check_plausible(name)
        return f"{name}: valid {version}"
    if isinstance(obj, dict) and "transformations" in obj and "job.visgeom" in artifacts():
        io.validate(artifacts()["job.visgeom"], obj, name)
        return f"{name}: valid visgeom job"
    raise InvalidInput(f"{name}: not a pixart file: no schema_version key (and not a visgeom job)")


def _validate_json_lines(data: bytes, name: str) -> str:
    """A JSON Lines file of one kind (e.g. nightly history.jsonl): every line against the model of
    the first line's ``schema_version`` (:func:`pixart_cli.io.parse_json_lines`; a torn last line
    is tolerated and named in the description)."""
    versions = by_schema_version()
    first = data.split(b"\n", 1)[0]
    obj = io.parse_json(first, f"{name}: line 1")
    version = obj.get("schema_version") if isinstance(obj, dict) else None
    model = versions.get(str(version))
    if model is None:
        raise InvalidInput(f"{name}: line 1: schema_version: unknown format {version!r}")
    lines = io.parse_json_lines(data, name, model)
    torn = f"; torn last line {lines.torn_line} ignored" if lines.torn_line is not None else ""
    return f"{name}: valid JSON Lines, {len(lines.items)} lines of {version}{torn}"
