"""Reading and writing the pipeline's files.

JSON goes through orjson. Whole-document files are written atomically: a temporary file in the same
directory, flushed and fsynced, then ``os.replace`` over the target, so an interrupted stage never
leaves a half-written file and never damages what was there. ``-`` means stdin / stdout. ``.gz``
files are read transparently.

Every failure to read becomes an :class:`~pixart_cli.errors.InvalidInput` whose message names the
file and the JSON path, e.g. ``rig.json: cameras[2].values: expected 6 numbers for eucm, got 5``.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import io as _stdio
import logging
import os
import zlib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, NamedTuple, TypeVar

import orjson
from pydantic import BaseModel, ValidationError

from pixart_cli.errors import InvalidInput, RuntimeFailure
from pixart_cli.formats import output, source

M = TypeVar("M", bound=BaseModel)

log = logging.getLogger(__name__)

STDIO = "-"


def display_name(path: str | os.PathLike[str]) -> str:
    """How a path is named in messages."""
    return "<stdin>" if str(path) == STDIO else str(path)


def output_name(path: str | os.PathLike[str]) -> str:
    """How an output path is named in messages (``-`` is stdout)."""
    return "<stdout>" if str(path) == STDIO else str(path)


def read_bytes(path: str | os.PathLike[str], *, max_bytes: int = source.MAX_DOCUMENT_BYTES,
               json_text: bool = False) -> bytes:
    """The bytes of a file (``-`` = stdin; ``.gz`` decompressed), read once from one handle (a
    FIFO or ``<(...)`` works; its SHA-256 is kept for :func:`sha256_file`). Missing file,
    directory, device, more than ``max_bytes`` or broken gzip -> InvalidInput. With
    ``json_text``, bytes that cannot be JSON text (``/dev/zero``, random data) are refused at the
    first piece that holds them."""
    with source.open_source(path) as src, _gzip_errors(path):
        return src.read_all(max_bytes, json_text=json_text)


def sha256_file(path: str | os.PathLike[str]) -> str | None:
    """Hex SHA-256 of a file's bytes as stored (None for stdin or an unreadable file). An input
    this process read to its end is not read again (its digest was taken while it was read); a
    pipe, FIFO or device is never opened for it (None unless it was read)."""
    if str(path) == STDIO:
        return None
    known = source.known_sha256(path)
    if known is not None or not source.is_regular(path):
        return known
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    except OSError:
        return None
    return digest.hexdigest()


def parse_json(data: bytes, name: str) -> Any:
    """Parse JSON bytes; errors name the file, line and column."""
    if not data.strip():
        raise InvalidInput(f"{name}: empty file, expected JSON")
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        hint = ""
        if any(tok in data for tok in (b"NaN", b"Infinity")):
            hint = " (NaN and Infinity are not valid JSON; write null for a missing value)"
        raise InvalidInput(
            f"{name}: line {exc.lineno} column {exc.colno}: not valid JSON: {exc.msg}{hint}"
        ) from None


def read_json(path: str | os.PathLike[str]) -> Any:
    """Parse a JSON file (``-`` = stdin)."""
    return parse_json(read_bytes(path, json_text=True), display_name(path))


def format_loc(loc: tuple[int | str, ...]) -> str:
    """Pydantic location tuple -> JSON path such as ``cameras[2].values``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _clean_message(err: Mapping[str, Any]) -> str:
    kind = err.get("type", "")
    msg = str(err.get("msg", ""))
    if kind == "missing":
        return "missing required field"
    if kind == "extra_forbidden":
        return "unknown key (not part of this format)"
    if kind in ("finite_number",):
        return "expected a finite number, got NaN or infinity"
    if kind == "literal_error" and "input" in err:
        return f"{msg}, got {err['input']!r}"
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    if kind in ("float_type", "int_type", "list_type", "dict_type", "string_type", "model_type",
                "bool_type", "int_parsing", "float_parsing") and "input" in err:
        shown = repr(err["input"])
        if len(shown) > 40:
            shown = shown[:37] + "..."
        msg = f"{msg}, got {shown}"
    return msg


def validation_message(exc: ValidationError, name: str) -> str:
    """One line for a validation failure: file, JSON path of the first error, what was wrong."""
    errors = exc.errors(include_url=False)
    # Pydantic reports each failed member of a union; the most specific (longest path) is the clearest.
    first = errors[0]
    loc = format_loc(tuple(p for p in first["loc"] if not _is_union_tag(p)))
    text = f"{name}: {loc + ': ' if loc else ''}{_clean_message(first)}"
    if len(errors) > 1:
        text += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
    return text


def _is_union_tag(part: int | str) -> bool:
    # pydantic puts the union member's type name into the location ("float", "list[float]", ...)
    return isinstance(part, str) and (part in ("float", "int", "str", "bool") or "[" in part
                                      or part.startswith("function-"))


def _expected_version(model: type[BaseModel]) -> str | None:
    field = model.model_fields.get("schema_version")
    args: tuple[Any, ...] = tuple(getattr(field.annotation, "__args__", ())) if field else ()
    return str(args[0]) if len(args) == 1 else None


def validate(model: type[M], data: Any, name: str) -> M:
    """Validate parsed JSON against a model, mapping failures to one InvalidInput line.

    A file of another pipeline kind (another ``schema_version``) is named as such, with the stage
    that makes the expected kind, instead of a list of field errors."""
    expected = _expected_version(model)
    if expected and isinstance(data, dict) and isinstance(data.get("schema_version"), str) \
            and data["schema_version"] != expected:
        raise InvalidInput(f"{name}: expected a {expected} file, got {data['schema_version']} "
                           f"(wrong file for this stage?)")
    if expected and isinstance(data, list):
        raise InvalidInput(f"{name}: expected a {expected} file (a JSON object), got a JSON array")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise InvalidInput(validation_message(exc, name)) from None


def read_model(path: str | os.PathLike[str], model: type[M]) -> M:
    """Read and validate a whole-document JSON file."""
    return validate(model, read_json(path), display_name(path))


class JsonLines(NamedTuple):
    """The records of a JSON Lines file (:func:`parse_json_lines`) and the 1-based line number of
    a torn last line that was skipped (None when the file ended cleanly)."""

    items: list[Any]
    torn_line: int | None


def parse_json_lines(data: bytes, name: str, model: type[BaseModel]) -> JsonLines:
    """Every line of a JSON Lines file of one model, validated (blank lines skipped).

    A last line without its newline that is not valid JSON is a torn write (a writer killed
    mid-line): it is skipped, logged as a warning and its number returned in ``torn_line``. Any
    other line that is not valid JSON or fails the model -> InvalidInput naming ``name`` and the
    line number."""
    raw = data.split(b"\n")
    items: list[Any] = []
    torn: int | None = None
    for i, text in enumerate(raw, start=1):
        if not text.strip():
            continue
        try:
            obj = orjson.loads(text)
        except orjson.JSONDecodeError as exc:
            if i == len(raw):
                torn = i
                log.warning("%s: line %d: torn last line (no newline, not valid JSON) ignored",
                            name, i)
                break
            raise InvalidInput(f"{name}: line {i}: not valid JSON: {exc.msg}") from None
        items.append(validate(model, obj, f"{name}: line {i}"))
    return JsonLines(items, torn)


def read_json_lines(path: str | os.PathLike[str], model: type[M]) -> list[M]:
    """The validated records of a JSON Lines file of one model (:func:`parse_json_lines`: a torn
    last line is skipped with a warning). Missing or unreadable file -> InvalidInput."""
    return parse_json_lines(read_bytes(path, json_text=True), display_name(path), model).items


def dump_json(obj: Any) -> bytes:
    """Deterministic, indented JSON bytes for ``obj`` (a model or plain data), with a final newline."""
    if isinstance(obj, BaseModel):
        obj = obj.model_dump(mode="json")
    # the newline appended by orjson itself: no second copy of a result's megabytes
    return orjson.dumps(obj, option=_DUMP_OPTIONS)


_DUMP_OPTIONS = orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_APPEND_NEWLINE


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` by the one rule for outputs (:mod:`pixart_cli.formats.output`):
    ``-`` = stdout; a FIFO or character device is streamed into; a symlink's target is replaced;
    any other path is replaced atomically (temporary file beside it, fsync, ``os.replace``; the old
    file's mode kept). Failures -> RuntimeFailure, the old file untouched."""
    output.write_file(path, data)


def write_files_atomic(files: Sequence[tuple[str | os.PathLike[str], bytes]]) -> None:
    """Write files that belong together so that they switch together: each complete beside its
    target before the first rename, the renames in order (the file naming the others last)
    (:func:`pixart_cli.formats.output.write_set`)."""
    output.write_set(files)


def is_stream_output(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` is ``-`` or is written as a stream (a FIFO or character device, also
    through a symlink), not replaced as a file: outputs that need files beside them refuse it."""
    return str(path) == STDIO or output.target_of(path)[0] == "stream"


def _target_mode(target: Path) -> int:
    """The mode a rewritten file should have: the old file's, else what open() would give."""
    return output.target_mode(target)


def _fsync_dir(directory: Path) -> None:
    output.fsync_dir(directory)


def write_model(path: str | os.PathLike[str], model: BaseModel) -> None:
    """Write a model as indented JSON, atomically."""
    write_bytes_atomic(path, dump_json(model))


def write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write plain data as indented JSON, atomically."""
    write_bytes_atomic(path, dump_json(obj))


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write text (UTF-8) atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def check_writable(path: str | os.PathLike[str]) -> None:
    """Fail early (RuntimeFailure) when an output path cannot be created, before any work is done
    (a symlink is checked at its target; a FIFO or character device needs write permission)."""
    if str(path) == STDIO:
        return
    kind, target = output.target_of(path)
    if kind == "stream":
        if not os.access(target, os.W_OK):
            raise RuntimeFailure(f"{target}: cannot write: permission denied")
        return
    directory = target.parent if str(target.parent) else Path(".")
    probe_dir = directory
    while not probe_dir.exists() and probe_dir != probe_dir.parent:
        probe_dir = probe_dir.parent
    if not os.access(probe_dir, os.W_OK | os.X_OK) or (target.exists() and not os.access(target, os.W_OK)):
        raise RuntimeFailure(f"{target}: cannot write: permission denied")
    if probe_dir.exists() and not probe_dir.is_dir():
        raise RuntimeFailure(f"{target}: cannot write: {probe_dir} is not a directory")


GZIP_MAGIC = source.GZIP_MAGIC


def is_gzip(path: str | os.PathLike[str]) -> bool:
    """Whether an input starts with the gzip magic, sniffed through its one handle: the bytes of a
    pipe or ``<(...)`` are kept for the next :func:`open_binary` / :func:`open_text` /
    :func:`open_input` of the same path (which then reads it whole, decompressed). Do not reopen
    such a path with ``open()`` or by its name in a library: the sniffed bytes would be lost."""
    with source.open_source(path) as src:
        return src.gzip


def open_input(path: str | os.PathLike[str]) -> source.Source:
    """Open an input once, from one handle (:class:`pixart_cli.formats.source.Source`): ``.stream``
    (decompressed binary), ``.gzip``, ``.lines()`` (capped line length; binary refused at the first
    line), ``.read_all()`` (capped), ``.unread()`` to hand sniffed bytes back. Its SHA-256 is taken
    while it is read (:func:`sha256_file` / :func:`input_file` then read nothing again). A FIFO or
    ``<(...)`` works; a device is refused (InvalidInput). Use as a context manager."""
    return source.open_source(path)


@contextlib.contextmanager
def _gzip_errors(path: str | os.PathLike[str]) -> Iterator[None]:
    """A gzip stream that is truncated or corrupt, found while it is read -> InvalidInput naming the file."""
    try:
        yield
    except (EOFError, gzip.BadGzipFile, zlib.error) as exc:
        raise InvalidInput(f"{display_name(path)}: broken gzip data: {exc}") from None


gzip_errors = _gzip_errors
"""Public name of :func:`_gzip_errors` for readers of an :func:`open_input` stream."""


@contextlib.contextmanager
def open_text(path: str | os.PathLike[str]) -> Iterator[IO[str]]:
    """Open a text file for reading (``-`` = stdin, ``.gz`` by magic bytes), from one handle: a
    pipe or stdin closed before its end can be opened again (:mod:`pixart_cli.formats.source`)."""
    with source.open_source(path) as src, _gzip_errors(path):
        text = _stdio.TextIOWrapper(src.stream, encoding="utf-8", errors="replace")
        try:
            yield text
        finally:
            with contextlib.suppress(ValueError):
                text.detach()


@contextlib.contextmanager
def open_binary(path: str | os.PathLike[str]) -> Iterator[IO[bytes]]:
    """Open a file for binary reading (``-`` = stdin, ``.gz`` by magic bytes), from one handle."""
    with source.open_source(path) as src, _gzip_errors(path):
        yield src.stream


def input_file(path: str | os.PathLike[str]) -> dict[str, str | None]:
    """``{path, sha256}`` for provenance."""
    return {"path": display_name(path), "sha256": sha256_file(path)}


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.resolve() == b.resolve():
            return True
        sa, sb = a.stat(), b.stat()
    except (OSError, RuntimeError):
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def refuse_output_is_input(output: str | os.PathLike[str], inputs: Mapping[str, Any]) -> None:
    """InvalidInput (exit 3) when the output path is one of the inputs (same path, or the same file
    through a link: same device and inode); ``inputs`` maps an option name to a path or a list of
    paths (other values are ignored). Writing the output would destroy the input it is made from."""
    if str(output) == STDIO:
        return
    out = Path(output)
    for opt, value in inputs.items():
        values = value if isinstance(value, list | tuple) else [value]
        for v in values:
            if not isinstance(v, str | os.PathLike) or str(v) == STDIO or not str(v):
                continue
            if _same_file(out, Path(v)):
                raise InvalidInput(f"{display_name(output)}: the output is also the input {opt} "
                                   f"({display_name(v)}): refusing to overwrite it; write to another file")


MAX_REFERENCED_BYTES = 512 * 1024 * 1024   # a file named inside another file (data_file, ...)


def referenced_file(ref: str, folder: str | os.PathLike[str], where: str, *,
                    max_bytes: int = MAX_REFERENCED_BYTES) -> Path:
    """The file a path found inside a file names (``residuals_file``, ``data_file``,
    ``provenance.inputs[].path``), resolved inside that file's ``folder`` only: InvalidInput (exit
    3, ``where`` names the place) when it is absolute, leaves the folder (``..``, a symlink out),
    is missing, is not a regular file (FIFO, device, directory) or is larger than ``max_bytes``."""
    if not isinstance(ref, str) or not ref or "\x00" in ref:
        raise InvalidInput(f"{where}: expected a file name, got {ref!r}")
    base = Path(folder).resolve()
    if Path(ref).is_absolute():
        raise InvalidInput(f"{where}: {ref!r} is an absolute path; files named inside a file must "
                           f"be in its folder ({base})")
    try:
        target = (base / ref).resolve()
    except (OSError, RuntimeError) as exc:
        raise InvalidInput(f"{where}: {ref!r}: cannot resolve: {exc}") from None
    if target != base and base not in target.parents:
        raise InvalidInput(f"{where}: {ref!r} is outside the file's folder {base}; copy it there")
    try:
        st = target.stat()
    except FileNotFoundError:
        raise InvalidInput(f"{where}: {ref!r}: no such file in {base}") from None
    except OSError as exc:
        raise InvalidInput(f"{where}: {ref!r}: cannot read: {exc.strerror or exc}") from None
    import stat as stat_mod

    if not stat_mod.S_ISREG(st.st_mode):
        raise InvalidInput(f"{where}: {ref!r} is not a regular file")
    if st.st_size > max_bytes:
        raise InvalidInput(f"{where}: {ref!r} is {st.st_size} bytes, more than the "
                           f"{max_bytes} allowed for a referenced file")
    return target
