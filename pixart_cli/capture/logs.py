"""Log formats: the registry, detection by suffix (``.gz`` included) and python-can's readers.

``candump`` (suffix ``.log``, or any file whose first line looks like candump ``-L``) uses the fast
vectorised parser of :mod:`pixart_cli.capture.candump`; every other format python-can reads by suffix
(``.asc .blf .csv .db .mf4 .trc``) goes through ``can.io``'s reader for that suffix, and
``canutils`` forces python-can's own candump reader (the benchmark's baseline).
"""

from __future__ import annotations

import gzip
import logging
from collections.abc import Generator
from pathlib import Path
from typing import Any

import numpy as np

from pixart_cli import io
from pixart_cli.capture.candump import iter_blocks, looks_like_candump
from pixart_cli.capture.sink import Block, Event
from pixart_cli.errors import InvalidInput, UnsupportedInput

log = logging.getLogger(__name__)

FAST_FORMATS = ("candump",)
"""Formats read by our own parser."""

MESSAGES_PER_BLOCK = 50_000

BlockIter = Generator[tuple[Block, list[Event], int], None, None]


def python_can_formats() -> dict[str, Any]:
    """python-can's reader classes by format name (its suffix without the dot), plus ``canutils``."""
    from can.io.player import MESSAGE_READERS

    out: dict[str, Any] = {suffix.lstrip("."): cls for suffix, cls in MESSAGE_READERS.items()
                           if suffix != ".log"}
    out["canutils"] = MESSAGE_READERS[".log"]
    return out


def format_names() -> list[str]:
    """Every value ``--format`` accepts."""
    return sorted({*FAST_FORMATS, *python_can_formats()})


def _is_gzip(path: str) -> bool:
    if path == io.STDIO:
        return False
    try:
        with open(path, "rb") as fh:
            return fh.read(2) == b"\x1f\x8b"
    except OSError:
        return False


def detect_format(path: str, fmt: str | None) -> str:
    """The format name for ``path`` (``fmt`` overrides); UnsupportedInput when unknown."""
    name = io.display_name(path)
    if fmt is not None:
        if fmt not in format_names():
            raise UnsupportedInput(f"{name}: unknown log format {fmt!r}, choose one of "
                                   f"{', '.join(format_names())}")
        return fmt
    if path == io.STDIO:
        return "candump"
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    suffix = suffixes[-1] if suffixes else ""
    if suffix == ".log":
        return "candump"
    readers = python_can_formats()
    if suffix.lstrip(".") in readers and suffix:
        return suffix.lstrip(".")
    if _sniff_candump(path):
        return "candump"
    raise UnsupportedInput(f"{name}: unknown log format {suffix or '(no suffix)'!r}; use --format, "
                           f"one of {', '.join(format_names())}")


def _sniff_candump(path: str) -> bool:
    try:
        with io.open_binary(path) as fh:
            for line in fh:
                if line.strip():
                    return looks_like_candump(line)
                break
    except (OSError, EOFError, InvalidInput):
        return False
    return False


def iter_log(path: str, fmt: str) -> BlockIter:
    """Blocks of frames from a log file of format ``fmt`` (see :func:`detect_format`)."""
    name = io.display_name(path)
    if fmt == "candump":
        with io.open_binary(path) as fh:
            try:
                yield from iter_blocks(fh)
            except (OSError, EOFError, ValueError) as exc:
                raise InvalidInput(f"{name}: cannot read as a candump log: {exc}") from None
        return
    yield from _iter_python_can(path, fmt)


def _iter_python_can(path: str, fmt: str) -> BlockIter:
    name = io.display_name(path)
    reader_cls = python_can_formats()[fmt]
    kwargs: dict[str, Any] = {"relative_timestamp": False} if fmt == "asc" else {}
    if path == io.STDIO:
        raise UnsupportedInput(f"{name}: format {fmt} cannot be read from stdin; pass a file")
    if not Path(path).exists():
        raise InvalidInput(f"{name}: no such file")
    try:
        if _is_gzip(path):
            from can.io.generic import TextIOMessageReader

            mode = "rt" if issubclass(reader_cls, TextIOMessageReader) else "rb"
            reader = reader_cls(gzip.open(path, mode), **kwargs)
        else:
            reader = reader_cls(path, **kwargs)
    except (ImportError, NotImplementedError) as exc:
        raise UnsupportedInput(f"{name}: format {fmt} needs a package that is not installed: {exc}") from None
    except Exception as exc:  # python-can raises many kinds for a bad file
        raise InvalidInput(f"{name}: cannot read as a {fmt} log: {type(exc).__name__}: {exc}") from None
    index = 0
    try:
        with reader:
            batch: list[Any] = []
            for msg in reader:
                batch.append(msg)
                if len(batch) >= MESSAGES_PER_BLOCK:
                    block, events = messages_to_block(batch, index + 1)
                    index += len(batch)
                    batch = []
                    yield block, events, MESSAGES_PER_BLOCK
            if batch:
                block, events = messages_to_block(batch, index + 1)
                index += len(batch)
                yield block, events, len(batch)
    except (InvalidInput, GeneratorExit):
        raise
    except Exception as exc:
        raise InvalidInput(f"{name}: message {index + 1}: cannot read as a {fmt} log: "
                           f"{type(exc).__name__}: {exc}") from None
    if index == 0 and Path(path).stat().st_size > 0:
        raise InvalidInput(f"{name}: python-can's {fmt} reader found no CAN message in it "
                           f"(not a {fmt} log?)")


def messages_to_block(msgs: list[Any], first: int, t_now: float | None = None) -> tuple[Block, list[Event]]:
    """python-can Messages -> a Block of standard data frames and Events for the rest.

    ``first`` is the 1-based number of the first message; ``t_now`` replaces missing timestamps."""
    t: list[float] = []
    ids: list[int] = []
    dlc: list[int] = []
    data: list[bytes] = []
    where: list[int] = []
    events: list[Event] = []
    for k, msg in enumerate(msgs, start=first):
        if msg.is_error_frame:
            events.append(Event(k, "error", "error frame"))
        elif msg.is_remote_frame:
            events.append(Event(k, "remote", f"remote frame {msg.arbitration_id:03X}"))
        elif msg.is_fd:
            events.append(Event(k, "fd", f"CAN FD frame {msg.arbitration_id:03X}"))
        elif msg.is_extended_id:
            events.append(Event(k, "extended", f"extended id {msg.arbitration_id:08X}",
                                int(msg.arbitration_id)))
        else:
            payload = bytes(msg.data or b"")
            if len(payload) > 8 or msg.dlc != len(payload):
                events.append(Event(k, "malformed", f"id {msg.arbitration_id:03X}: DLC {msg.dlc} with "
                                                    f"{len(payload)} data bytes"))
                continue
            t.append(float(msg.timestamp) if msg.timestamp or t_now is None else t_now)
            ids.append(int(msg.arbitration_id))
            dlc.append(len(payload))
            data.append(payload.ljust(8, b"\0"))
            where.append(k)
    n = len(t)
    arr = np.frombuffer(b"".join(data), dtype=np.uint8).reshape(n, 8) if n else np.zeros((0, 8), np.uint8)
    block = Block(np.asarray(t, dtype=np.float64), np.asarray(ids, dtype=np.int64),
                  np.asarray(dlc, dtype=np.int64), arr, np.asarray(where, dtype=np.int64))
    return block, events
