"""The Waymo Open Motion importer: TFRecord framing and checksums, the Scenario proto schema, and the conversion.

The expectations are independent of the importer's schema: the real file is read back here by a minimal protobuf
wire-format reader, and the hand-built record is written by a minimal encoder, both using the field numbers of
``../shared/specs/waymo_open_motion.md`` typed in below.
"""

import struct
import subprocess
import sys

import numpy as np
import pytest
from builders import SHARED_DATA, needs_data

from cosim.core.scenario import TL_GREEN, TL_RED
from cosim.errors import CosimError
from cosim.io.waymo import DEFAULT_WIDTH_M, MPH, convert_womd

WOMD = SHARED_DATA / "waymo_open_motion"
REAL = WOMD / "motion_data_one_scenario.tfrecord"


# --- a minimal protobuf wire format (varint, fixed64, length-delimited, fixed32) ---

def _varint(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[pos]
        value |= (byte & 0x7F) << shift
        pos += 1
        if not byte & 0x80:
            return value, pos
        shift += 7


def _fields(data: bytes) -> list[tuple[int, object]]:
    """(field number, raw value) of a message: ints, 8-byte or 4-byte strings for fixed fields, bytes otherwise."""
    out, pos = [], 0
    while pos < len(data):
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(data, pos)
        elif wire == 1:
            value, pos = data[pos:pos + 8], pos + 8
        elif wire == 2:
            size, pos = _varint(data, pos)
            value, pos = data[pos:pos + size], pos + size
        elif wire == 5:
            value, pos = data[pos:pos + 4], pos + 4
        else:
            raise AssertionError(f"wire type {wire}")
        out.append((number, value))
    return out


def _get(fields, number):
    return [v for n, v in fields if n == number]


def _key(number: int, wire: int) -> bytes:
    return _enc_varint(number << 3 | wire)


def _enc_varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _msg(number: int, payload: bytes) -> bytes:
    return _key(number, 2) + _enc_varint(len(payload)) + payload


def _int(number: int, value: int) -> bytes:
    return _key(number, 0) + _enc_varint(value)


def _double(number: int, value: float) -> bytes:
    return _key(number, 1) + struct.pack("<d", value)


def _float(number: int, value: float) -> bytes:
    return _key(number, 5) + struct.pack("<f", value)


def _point(number: int, x: float, y: float) -> bytes:
    return _msg(number, _double(1, x) + _double(2, y) + _double(3, 0.0))


def _crc(data: bytes) -> int:
    import crc32c

    crc = crc32c.crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _record(payload: bytes) -> bytes:
    head = struct.pack("<Q", len(payload))
    return head + struct.pack("<I", _crc(head)) + payload + struct.pack("<I", _crc(payload))


# --- a hand-built scenario ---

def _state(x: float, y: float, valid: bool = True) -> bytes:
    return (_double(2, x) + _double(3, y) + _double(4, 0.0) + _float(5, 4.5) + _float(6, 2.0) + _float(7, 1.5)
            + _float(8, 0.0) + _float(9, 10.0) + _float(10, 0.0) + _int(11, int(valid)))


def _lane(fid: int, x0: float, x1: float, y: float, mph: float, kind: int = 2, entry=(), exit_=(),
          interpolating: bool = False, extra: bytes = b"") -> bytes:
    points = b"".join(_point(8, x, y) for x in np.linspace(x0, x1, 11))
    lane = (_double(1, mph) + _int(2, kind) + _int(3, int(interpolating)) + points
            + b"".join(_int(9, e) for e in entry) + b"".join(_int(10, e) for e in exit_) + extra)
    return _msg(8, _int(1, fid) + _msg(3, lane))


def _hand_scenario(sdc: int = 1) -> bytes:
    """Lane 1 (y 0, x 0..100, 30 mph, boundary lines 1.6 m either side, lane 3 to its left) -> signalised lane 2
    (x 100..120, no limit) -> lane 4 (x 120..220, 25 mph); lane 5 a bike lane. Five steps at 0.1 s, present at 1:
    the SDC drives lane 1 at x = 60 + step; a car on lane 3; a pedestrian seen only in the history; a cyclist from
    step 2. The signal on lane 2: stop, stop, stop, go, go."""
    boundary = lambda side, line: _msg(side, _int(1, 0) + _int(2, 10) + _int(3, line))  # noqa: E731
    neighbour = lambda side, fid: _msg(side, _int(1, fid) + _int(2, 0) + _int(3, 10) + _int(4, 0) + _int(5, 10))  # noqa: E731
    features = [
        _lane(1, 0, 100, 0, 30, exit_=(2,), extra=boundary(13, 10) + boundary(14, 11) + neighbour(11, 3)),
        _lane(2, 100, 120, 0, 0, entry=(1,), exit_=(4,)),
        _lane(3, 0, 100, 3.2, 30, extra=neighbour(12, 1)),
        _lane(4, 120, 220, 0, 25, entry=(2,)),
        _lane(5, 0, 100, -3.0, 15, kind=3),
        _msg(8, _int(1, 10) + _msg(4, _int(1, 2) + _point(2, 0, 1.6) + _point(2, 100, 1.6))),
        _msg(8, _int(1, 11) + _msg(5, _int(1, 1) + _point(2, 0, -1.6) + _point(2, 100, -1.6))),
        _msg(8, _int(1, 20) + _msg(8, b"".join(_point(1, x, y) for x, y in ((50, -5), (54, -5), (54, 5), (50, 5))))),
    ]
    steps = range(5)
    tracks = [
        _msg(2, _int(1, 7) + _int(2, 1) + b"".join(_msg(3, _state(5 + s, 3.2)) for s in steps)),
        _msg(2, _int(1, 8) + _int(2, 1) + b"".join(_msg(3, _state(60 + s, 0.0)) for s in steps)),
        _msg(2, _int(1, 9) + _int(2, 2) + b"".join(_msg(3, _state(50, -4, s == 0)) for s in steps)),
        _msg(2, _int(1, 11) + _int(2, 3) + b"".join(_msg(3, _state(30, 1, s >= 2)) for s in steps)),
    ]
    signal = [4, 4, 4, 6, 6]
    lights = [_msg(7, _msg(1, _int(1, 2) + _int(2, code) + _point(3, 100, 0))) for code in signal]
    return (b"".join(_double(1, 0.1 * s) for s in steps) + b"".join(tracks) + _msg(5, b"hand")
            + _int(6, sdc) + b"".join(lights) + b"".join(features) + _int(10, 1))


def test_hand_built_record_converts_as_specified(tmp_path):
    path = tmp_path / "hand.tfrecord"
    path.write_bytes(_record(_hand_scenario()))
    [s] = convert_womd(path)
    assert (s.id, s.dt, s.num_steps, s.history.num_steps, s.city) == ("hand", 0.1, 4, 1, "unknown")
    np.testing.assert_allclose(s.ego.x[0], [61, 62, 63, 64])
    np.testing.assert_allclose(s.history.ego.x[0], [60])
    assert s.agents.ids == ("7", "11") and s.agents.types == ("vehicle", "bicycle")  # the pedestrian: history only
    assert s.agents.valid[1].tolist() == [False, True, True, True]
    lanes = s.lane_graph.by_id
    assert set(lanes) == {"1", "2", "3", "4"}  # the bike lane is left out
    assert lanes["1"].left == "3" and lanes["3"].right == "1" and lanes["1"].successors == ("2",)
    assert lanes["2"].is_connector and (lanes["2"].left, lanes["2"].right) == (None, None)
    assert lanes["1"].width == pytest.approx(3.2) and lanes["3"].width == DEFAULT_WIDTH_M
    assert lanes["1"].speed_limit == pytest.approx(30 * 0.44704) and lanes["4"].speed_limit == pytest.approx(11.176)
    assert lanes["2"].speed_limit == pytest.approx(30 * 0.44704)  # no limit: the greater of the lanes it joins
    assert s.traffic_lights.lane_ids == ("2",)
    assert s.traffic_lights.states[:, 0].tolist() == [TL_RED, TL_RED, TL_GREEN, TL_GREEN]  # the scenario's steps
    assert len(s.lane_graph.crosswalks) == 1


def test_records_are_all_converted_and_checksums_checked(tmp_path):
    good = _record(_hand_scenario())
    path = tmp_path / "two.tfrecord"
    path.write_bytes(good + good)
    assert len(convert_womd(path)) == 2
    cases = {"truncated": good[:-100], "payload checksum": good[:40] + bytes([good[40] ^ 1]) + good[41:],
             "length checksum": b"\x00" * 12 + good[12:], "truncated header": good + good[:5]}
    for message, data in cases.items():
        path.write_bytes(data)
        with pytest.raises(CosimError, match=message):
            convert_womd(path)
    path.write_bytes(_record(_hand_scenario(sdc=9)))
    with pytest.raises(CosimError, match="sdc_track_index 9"):
        convert_womd(path)
    path.write_bytes(_record(b"\xff\xff\xff"))
    with pytest.raises(CosimError, match="not a Scenario proto"):
        convert_womd(path)


def test_cosim_convert_refuses_a_corrupt_file_in_one_line_and_writes_nothing(tmp_path):
    path = tmp_path / "bad.tfrecord-00000-of-00001"
    path.write_bytes(_record(_hand_scenario())[:-10])
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "convert", str(path), "--out", str(out), "--quiet"],
                          capture_output=True, text=True)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and not out.exists()
    assert len(lines) == 1 and "bad.tfrecord-00000-of-00001: record 0: truncated" in lines[0]


@needs_data(WOMD)
def test_real_file_matches_its_own_bytes():
    """The real record read here by the wire-format reader: id, present step, the SDC's states, the agents kept,
    the speed limits and the signals."""
    data = REAL.read_bytes()
    (length,) = struct.unpack("<Q", data[:8])
    top = _fields(data[12:12 + length])
    sdc, now = _get(top, 6)[0], _get(top, 10)[0]
    tracks = [_fields(t) for t in _get(top, 2)]
    states = [[_fields(s) for s in _get(t, 3)] for t in tracks]

    def column(track: int, number: int, fmt: str) -> np.ndarray:
        return np.array([struct.unpack(fmt, _get(s, number)[0])[0] if _get(s, number) else 0.0
                         for s in states[track]])

    valid = [np.array([bool(_get(s, 11) and _get(s, 11)[0]) for s in t]) for t in states]
    [s] = convert_womd(REAL)
    assert s.id == _get(top, 5)[0].decode() == "637f20cafde22ff8"
    assert s.history.num_steps == now == 10 and s.num_steps == len(_get(top, 1)) - now == 81
    np.testing.assert_array_equal(s.ego.x[0], column(sdc, 2, "<d")[now:])
    np.testing.assert_array_equal(s.history.ego.y[0], column(sdc, 3, "<d")[:now])
    np.testing.assert_allclose(s.ego.yaw[0], column(sdc, 8, "<f")[now:])
    kept = [str(_get(t, 1)[0]) for i, t in enumerate(tracks) if i != sdc and valid[i][now:].any()]
    assert list(s.agents.ids) == kept
    lanes = {_get(f, 1)[0]: _fields(_get(f, 3)[0]) for f in map(_fields, _get(top, 8)) if _get(f, 3)}
    for lane in s.lane_graph.lanes:
        mph = struct.unpack("<d", _get(lanes[int(lane.id)], 1)[0])[0] if _get(lanes[int(lane.id)], 1) else 0.0
        if mph > 0:
            assert lane.speed_limit == pytest.approx(mph * MPH)
    signals = {}
    for step, dyn in enumerate(_get(top, 7)[now:]):
        for lane_state in map(_fields, _get(_fields(dyn), 1)):
            signals.setdefault(str(_get(lane_state, 1)[0]), []).append((step, _get(lane_state, 2)[0]))
    in_map = {lane for lane in signals if lane in s.lane_graph.by_id}
    assert set(s.traffic_lights.lane_ids) == in_map and len(in_map) == 12
    codes = {0: 3, 1: TL_RED, 4: TL_RED, 3: TL_GREEN, 6: TL_GREEN, 2: 1, 5: 1}
    for column_index, lane in enumerate(s.traffic_lights.lane_ids):
        assert s.lane_graph.by_id[lane].is_connector
        for step, state in signals[lane]:
            assert s.traffic_lights.states[step, column_index] == codes[state]


@needs_data(WOMD)
def test_real_lane_outlines_lie_on_the_recorded_boundary_lines():
    """Lanes tile the road from WOMD's own boundaries: read back here by the wire-format reader, every outline point
    beside a centerline point whose lane records its own boundary on that side lies on that boundary line (within
    2 cm), and most normal lanes have an outline."""
    import shapely

    data = REAL.read_bytes()
    (length,) = struct.unpack("<Q", data[:8])
    features = list(map(_fields, _get(_fields(data[12:12 + length]), 8)))

    def points(message_list) -> np.ndarray:
        return np.array([[struct.unpack("<d", _get(_fields(p), k)[0])[0] for k in (1, 2)] for p in message_list])

    polylines = {_get(f, 1)[0]: points(_get(_fields((_get(f, 4) or _get(f, 5))[0]), 2))
                 for f in features if _get(f, 4) or _get(f, 5)}
    lines = {k: shapely.LineString(v) for k, v in polylines.items() if len(v) >= 2}
    lanes = {str(_get(f, 1)[0]): _fields(_get(f, 3)[0]) for f in features if _get(f, 3)}
    [s] = convert_womd(REAL)
    normal = [lane for lane in s.lane_graph.lanes if not lane.is_connector]
    assert sum(lane.polygon is not None for lane in normal) >= 0.7 * len(normal)
    checked = on_line = 0
    for lane in s.lane_graph.lanes:
        if lane.polygon is None:
            continue
        n = len(points(_get(lanes[lane.id], 8)))
        assert len(lane.polygon) == 2 * n and shapely.Polygon(lane.polygon).is_valid
        centre = np.asarray(lane.centerline)
        for field, side in ((13, lane.polygon[:n]), (14, lane.polygon[n:][::-1])):
            ok = np.zeros(n, bool)  # a point where segments meet may follow either line
            covered, on = np.zeros(n, bool), np.zeros(n, bool)
            for segment in map(_fields, _get(lanes[lane.id], field)):
                start, end = (_get(segment, 1) or [0])[0], (_get(segment, 2) or [0])[0]
                line = lines.get(_get(segment, 3)[0])
                if line is None:
                    continue
                at = slice(start, end + 1)
                gaps = shapely.distance(shapely.points(side[at]), line)
                # where the line's nearest point is ahead or behind (past its end), the outline keeps that distance
                # out along the normal instead
                out = np.abs(np.linalg.norm(side[at] - centre[at], axis=1)
                             - shapely.distance(shapely.points(centre[at]), line))
                ok[at] |= (gaps < 0.02) | (out < 0.02)
                on[at] |= gaps < 0.02
                covered[at] = True
            assert ok[covered].all(), (lane.id, field)
            checked += int(covered.sum())
            on_line += int(on.sum())
    assert checked > 500 and on_line > 0.9 * checked


@needs_data(WOMD)
def test_real_scenario_runs_in_sumo_with_its_signals(tmp_path):
    """Converted with cosim convert (auto-detected), every logged signal reaches SUMO as a traffic-light link on
    its connector, and log replay reproduces the log."""
    import json

    from cosim.env.env import prepare_network
    from cosim.scenario import load

    out = tmp_path / "scen"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "convert", str(WOMD), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    scenario = load(out / "637f20cafde22ff8")
    assert scenario.route and scenario.goal is not None
    controlled = {connector for links in prepare_network(scenario).tls_links.values() for _, connector in links}
    assert set(scenario.traffic_lights.lane_ids) <= controlled  # the node's other links are SUMO's too
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(out), "--planner", "log-replay",
                           "--out", str(tmp_path / "run"), "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "run" / "637f20cafde22ff8" / "result.json").read_text())
    assert result["validity"]["teleports"] == 0 and result["realism"]["ade_m"] == pytest.approx(0.0, abs=1e-6)
