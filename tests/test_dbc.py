"""pixart dbc: cantools reads the DBC and decodes REFERENCE.md's worked example; the layout."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from pixart_cli import protocol
from tests.conftest import run_cli

CANTOOLS = Path(sys.executable).parent / "cantools"


@pytest.fixture
def dbc_path(tmp_path: Path, sample_rig_path: Path) -> Path:
    out = tmp_path / "pixart.dbc"
    run_cli(["dbc", "--rig", sample_rig_path, "-o", out])
    return out


def test_worked_example(dbc_path: Path) -> None:
    db = cantools.database.load_file(str(dbc_path))
    assert db.decode_message(0x068, bytes.fromhex("0331027701B20273")) == {
        "x0": 817, "y0": 631, "x1": 434, "y1": 627}
    second = db.decode_message(0x069, bytes.fromhex("02EE023200FF03FF"))
    assert (second["x2"], second["y2"], second["x3"]) == (750, 562, 255)
    assert str(second["y3"]) == "absent"
    assert db.get_message_by_frame_id(0x068).name == "cam02_p01"


def test_layout_matches_the_protocol(dbc_path: Path, sample_rig_dict: dict) -> None:
    """Every message: 8 bytes, four big-endian uint16 at Motorola start bits 7, 23, 39, 55; and the
    DBC decodes any payload exactly as protocol.decode_payload does."""
    db = cantools.database.load_file(str(dbc_path))
    assert len(db.messages) == 2 * len(sample_rig_dict["cameras"])
    payload = protocol.encode_payload(1, 1023, 65535, 300)
    for msg in db.messages:
        assert msg.length == 8
        assert [(s.start, s.length, s.byte_order, s.is_signed) for s in msg.signals] == [
            (b, 16, "big_endian", False) for b in (7, 23, 39, 55)]
        values = db.decode_message(msg.frame_id, payload, decode_choices=False)
        assert tuple(values.values()) == protocol.decode_payload(payload)


@pytest.mark.parametrize("lines", [
    "  slcan0  068   [8]  03 31 02 77 01 B2 02 73\n  slcan0  069   [8]  02 EE 02 32 00 FF 03 FF\n",
    "(1525255426.863506) slcan0 068#0331027701B20273\n(1525255426.863507) slcan0 069#02EE023200FF03FF\n",
], ids=["candump", "candump-L"])
def test_cantools_decode_reads_candump_output(dbc_path: Path, lines: str) -> None:
    result = subprocess.run([str(CANTOOLS), "decode", str(dbc_path)], input=lines,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    out = result.stdout
    for text in ("x0: 817", "y0: 631", "x1: 434", "y1: 627", "x2: 750", "y2: 562", "x3: 255", "y3: absent"):
        assert text in out


def test_default_rig_and_stdout() -> None:
    text = run_cli(["dbc", "-o", "-"]).stdout
    db = cantools.database.load_string(text, "dbc")
    assert sorted(m.frame_id for m in db.messages) == list(range(0x64, 0x84))
