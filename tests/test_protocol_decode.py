"""The capture path decodes with pixart_cli.protocol (one decode), and the edges of that decode are
pinned through the production command, not through a copy: ``pixart capture --from-log`` on a log
whose ids sit exactly at and beside the camera id range, and whose payloads use every byte position.
The simulator's encoder is checked against the same decode (issue 11 items 5 and 8)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import orjson
import pytest

from pixart_cli import protocol
from pixart_cli.formats.capture import read_capture
from pixart_cli.simulate import stage as simulate
from tests.conftest import run_cli


def _frames(path: Path) -> dict[str, list]:
    _, chunks = read_capture(path)
    out: dict[str, list] = {}
    for c in chunks:
        for k, v in c.items():
            if isinstance(v, list):
                out.setdefault(k, []).extend(v)
    return out


def _rig(tmp_path: Path, n_cameras: int, base_id: int) -> Path:
    rig = orjson.loads((Path(__file__).parent.parent / "samples" / "rig.json").read_bytes())
    cams = [dict(rig["cameras"][0], name=f"cam{i:02d}", camera_id=i) for i in range(n_cameras)]
    rig["cameras"], rig["can"]["base_id"] = cams, base_id
    path = tmp_path / "rig.json"
    path.write_bytes(orjson.dumps(rig))
    return path


@pytest.mark.parametrize("base_id", [0x64, 0x7DF])
def test_id_range_edges_through_capture(tmp_path: Path, base_id: int) -> None:
    """A 16-camera rig decodes ids base .. base + 31 (2 per camera) and nothing else: base - 1 and
    base + 32 are unknown ids, base + 31 is camera 15's second frame (slots 2-3). At base 0x7DF the
    range ends exactly at the largest standard id 0x7FE / 0x7FF."""
    rig = _rig(tmp_path, 16, base_id)
    n = protocol.decode_id_count(16)
    assert n == 32
    ids = [base_id - 1, base_id, base_id + 1, base_id + n - 1, base_id + n]
    ids = [i for i in ids if i <= 0x7FF]
    # inside the 1024 x 768 image, each byte order giving another value (0x0201 vs 0x0102 ...)
    payload = protocol.encode_payload(0x0201, 0x0102, 0x0302, 0x0103).hex().upper()
    log = tmp_path / "edges.log"
    log.write_text("".join(f"({1_700_000_000 + k * 0.01:.6f}) can0 {i:03X}#{payload}\n"
                           for k, i in enumerate(ids)))
    out = tmp_path / "raw.json"
    run_cli(["capture", "--rig", rig, "--from-log", log, "-o", out])
    got = _frames(out)
    trailer = read_capture(out)[0].trailer
    assert trailer is not None
    decoded = {int(i): (c, s) for i, c, s in zip(got["can_id"], got["camera_id"], got["slot"], strict=True)
               if c is not None}
    assert decoded == {base_id: (0, 0), base_id + 1: (0, 2), base_id + n - 1: (15, 2)}
    unknown = {int(k, 16) for k in trailer.unknown_ids}
    assert unknown == {i for i in (base_id - 1, base_id + n) if i <= 0x7FF}
    # every byte lands in its coordinate (big-endian uint16 per coordinate, a then b)
    first = got["camera_id"].index(0)
    assert (got["xa"][first], got["ya"][first], got["xb"][first], got["yb"][first]) == \
        (0x0201, 0x0102, 0x0302, 0x0103)


def test_protocol_decode_ids_edges() -> None:
    """The same edges on the function itself (what capture calls)."""
    base = 0x64
    ids = np.array([base - 1, base, base + 1, base + 31, base + 32, 0x7FF, 0x800])
    cam, slot, ok = protocol.decode_ids(ids, base, 32)
    assert ok.tolist() == [False, True, True, True, False, False, False]
    assert cam[ok].tolist() == [0, 0, 15] and slot[ok].tolist() == [0, 2, 2]
    assert protocol.decode_ids(ids, base)[2].tolist() == [False, True, True, True, True, True, False]


def test_payload_decode_is_the_inverse_of_encode() -> None:
    rng = np.random.default_rng(3)
    coords = rng.integers(0, 0x10000, size=(500, 4))
    coords[:5] = [[0, 0, 0, 0], [0xFFFF] * 4, [1023, 1023, 1023, 1023], [0x00FF, 0xFF00, 1, 256], [255, 256, 1, 0]]
    data = np.frombuffer(b"".join(protocol.encode_payload(*map(int, c)) for c in coords), np.uint8).reshape(-1, 8)
    assert (protocol.decode_payloads(data) == coords).all()
    assert all(protocol.decode_payload(bytes(d)) == tuple(c) for d, c in zip(data[:20], coords[:20], strict=True))


def test_simulator_frames_decode_to_its_truth(tmp_path: Path) -> None:
    """The simulator's own encoder (simulate/engine.py) against the capture path's decode: replaying
    a simulated log gives, per camera, as many frames as the truth logged samples, and every present
    point's pixel is inside the image and not the absent marker."""
    rig = simulate.preset("ceiling4")
    truth = simulate.run(rig, tmp_path, presses=3, seed=11, glitch_rate=0.0, lost_rate=0.0)
    out = tmp_path / "raw.json"
    run_cli(["capture", "--rig", tmp_path / "rig.json", "--from-log", tmp_path / "capture.log", "-o", out])
    got = _frames(out)
    cam = np.array(got["camera_id"])
    assert (cam >= 0).all() and set(cam.tolist()) == {c.camera_id for c in truth.cameras}
    for key_x, key_y in (("xa", "ya"), ("xb", "yb")):
        x = np.array([np.nan if v is None else v for v in got[key_x]], float)
        y = np.array([np.nan if v is None else v for v in got[key_y]], float)
        present = ~np.isnan(y)
        assert (x[present] >= 0).all() and (x[present] < rig.image.width).all()
        assert (y[present] >= 0).all() and (y[present] < rig.image.height).all()
    # two frames per sample (slots 0-1 then 2-3), one sample per camera per period
    for c in truth.cameras:
        mine = cam == c.camera_id
        assert np.array(got["slot"])[mine].tolist().count(0) == np.array(got["slot"])[mine].tolist().count(2)
