"""dpp info, dpp view and dpp report on damaged and foreign files: never a traceback, never
a hang, and info flags every file whose CRC check fails.

The files are cut, flipped and zeroed at random (hypothesis) from a small real recording
(made with the Recorder, many small chunks, raw frames). The CRC oracle is independent of
dpp: mcap's own streaming reader with ``validate_crcs=True`` (chunk and data-section CRCs).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from mcap.stream_reader import CRCValidationError, StreamReader

from dpp.cli import main
from ingest.ingest import ingest
from test_ingest import synth

ROOT = Path(__file__).resolve().parent.parent
LIMIT_S = 30  # a call taking longer than this counts as a hang


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("damaged") / "base.mcap"
    synth(path, seconds=2.0, seed=3, frames=True, chunk_size=16 << 10)  # many small chunks
    return path.read_bytes()


def _alarm(signum, frame):
    raise TimeoutError(f"a dpp command took more than {LIMIT_S} s (a hang)")


def run(argv: list[str]) -> tuple[int, str, str]:
    """The CLI in-process: (exit status, stdout, stderr); an exception (a traceback) or a
    call over LIMIT_S fails the test."""
    out, err = io.StringIO(), io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(LIMIT_S)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return code, out.getvalue(), err.getvalue()


def mcap_crc_fails(data: bytes) -> bool:
    """True when mcap's reader finds a chunk or data-section CRC mismatch (other errors,
    such as the end of a cut file or a damaged length, are not CRC failures)."""
    try:
        for _ in StreamReader(io.BytesIO(data), validate_crcs=True, record_size_limit=64 << 20).records:
            pass
    except CRCValidationError:
        return True
    except Exception:  # noqa: BLE001 - mcap's reader fails in many ways on damaged input
        return False
    return False


def damage(data, raw: bytes) -> tuple[bytes, str]:
    """Draw a damaged copy of ``raw``: a cut, one-byte flips, a zeroed block, or a mix."""
    kind = data.draw(st.sampled_from(["cut", "flip", "zero", "cut+flip"]), label="kind")
    b = bytearray(raw)
    anywhere = st.one_of(st.integers(0, len(raw) - 1), st.integers(len(raw) // 3, len(raw) - 1))  # mostly salvageable
    if kind in ("flip", "cut+flip"):
        for off, mask in data.draw(st.lists(st.tuples(anywhere, st.integers(1, 255)),
                                            min_size=1, max_size=3), label="flips"):
            b[off] ^= mask
    if kind == "zero":
        start = data.draw(anywhere, label="zero_start")
        n = data.draw(st.integers(1, 4096), label="zero_len")
        b[start:start + n] = bytes(len(b[start:start + n]))
    if kind.startswith("cut"):
        b = b[:data.draw(anywhere, label="cut")]
    return bytes(b), kind


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_damaged_recordings_never_crash_info_view_report(base, tmp_path_factory, data):
    b, kind = damage(data, base)
    d = tmp_path_factory.mktemp("case")
    path = d / "case.mcap"
    path.write_bytes(b)
    changed = b != base

    code, out, err = run(["info", str(path), "--json"])
    if code == 0:
        info = json.loads(out)
        event(f"info: {'damaged' if info['damaged'] else 'truncated' if info['truncated'] else 'complete'}")
        if mcap_crc_fails(b):
            event("mcap finds a CRC mismatch")
            assert info["damaged"] is not None, (kind, info["lost"])
        if changed:  # every byte of an MCAP file is covered by a CRC, a record check or the magic
            assert not info["complete"], kind
            assert f"dpp info: warning: {path}: " in err and err.count("\n") == 1
        else:
            assert info["complete"] and info["damaged"] is None and not err
        if info["damaged"] is not None and info["damaged"]["offset"] is not None:
            assert 0 < info["damaged"]["offset"] < len(b)
    else:
        assert code == 1 and err.startswith(f"dpp info: error: {path}: ") and err.count("\n") == 1, err
        assert len(b) < 8 or b[:8] != base[:8]  # refused only when it is no MCAP file at all

    # view and report read it as ingest does: the same files are refused
    command = data.draw(st.sampled_from(["view", "report", "neither", "neither"]), label="command")
    if command == "neither":
        return
    s = ingest([str(path)], str(d / "reference"))
    refused = s.inputs[0]["status"] == "failed"
    event(f"{command}: {s.inputs[0]['status']}")
    if command == "view":
        code, out, err = run(["view", str(path), "--out", str(d / "v.rrd"), "--json"])
        produced = (d / "v.rrd").exists()
    else:
        code, out, err = run(["report", str(path), "--out", str(d / "rep"), "--json"])
        produced = (d / "rep" / "index.html").exists()
    assert "Traceback" not in err
    if refused:
        assert code == 1 and not produced
        assert err == f"dpp {command}: error: {path}: {s.failed[0]['error']}\n"
    else:
        assert code == 0 and produced, err
        json.loads(out)
        if s.inputs[0]["status"] == "partial":
            assert f"dpp {command}: {path}: warning: salvaged up to its last good chunk: " in err


def _ros2_like(path: Path) -> None:
    """A valid MCAP file that is not a dpp recording (a ROS 2 style string topic)."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        for i in range(10):
            w.add_message(cid, log_time=i * 1000, publish_time=i * 1000, data=b"\x00\x01\x00\x00hi\x00\x00")
        w.finish()


def test_foreign_and_tiny_files_are_refused_with_ingests_message(base, tmp_path):
    ros = tmp_path / "ros2.mcap"
    _ros2_like(ros)
    s = ingest([str(ros)], str(tmp_path / "ds"))
    assert s.inputs[0]["status"] == "failed" and "not a dpp recording" in s.failed[0]["error"]
    for command in ("view", "report"):
        out = tmp_path / ("x.rrd" if command == "view" else "rep")
        code, _, err = run([command, str(ros), "--out", str(out)])
        assert code == 1 and err == f"dpp {command}: error: {ros}: {s.failed[0]['error']}\n"
        assert not out.exists()
    code, out, err = run(["info", str(ros), "--json"])  # info describes any MCAP file
    info = json.loads(out)
    assert code == 0 and info["complete"] and info["damaged"] is None and info["message_count"] == 10
    for n in (0, 3, 7):
        tiny = tmp_path / f"tiny{n}.mcap"
        tiny.write_bytes(base[:n])
        for argv in (["info", str(tiny)], ["view", str(tiny), "--out", str(tmp_path / "t.rrd")],
                     ["report", str(tiny), "--out", str(tmp_path / "t")]):
            code, _, err = run(argv)
            assert code == 1 and err.startswith(f"dpp {argv[0]}: error: {tiny}: ") and err.count("\n") == 1, err


def test_damaged_files_through_the_installed_command(base, tmp_path):
    """A few cases as a user runs them (a subprocess each): exit status, one line, no traceback."""
    flipped = bytearray(base)
    flipped[len(base) // 2] ^= 0x10
    cases = {"cut.mcap": base[:len(base) // 3], "flip.mcap": bytes(flipped), "tiny.mcap": base[:5]}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for name, argv, want in (("cut.mcap", ["info"], 0), ("flip.mcap", ["view", "--out", "f.rrd", "--no-frames"], 0),
                             ("tiny.mcap", ["report", "--out", "rep"], 1)):
        p = subprocess.run([sys.executable, "-m", "dpp.cli", argv[0], name, *argv[1:]], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == want, p.stderr
        assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert name in p.stderr
