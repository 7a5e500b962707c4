"""MCAP run logs: a synthetic run written and read back, checked against the declared JSON
schemas and against mcap's own reader; SIGKILL recovery; damaged and foreign files."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import struct
import subprocess
import sys
import zlib
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import Writer as McapLibWriter

from rig.bus.frames import Frame, TimedFrame
from rig.errors import ConfigError, LogFormatError
from rig.logs import reader as mcap_read
from rig.logs.writer import TOPIC_FRAMES, TOPIC_STATE, McapFileWriter, RunLogWriter

CHUNK = 16 * 1024
CONFIG = {"seed": "7", "delay_ns": "150000", "fmu_sha256": "ab" * 32, "note": "ünïcode ok"}
SENDERS = ("controller", "drive", "encoder1", "encoder2")

State = tuple[int, tuple[float, ...], float, bool]


def synthetic_frames(n: int, seed: int = 1) -> list[TimedFrame]:
    """Frames of every shape: 11/29-bit ids, 0-8 data bytes, remote frames, several senders."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        extended = i % 11 == 0
        can_id = rng.randrange(1 << 29) if extended else rng.randrange(1 << 11)
        remote = i % 17 == 0
        data = b"" if remote else rng.randbytes(rng.randrange(9))
        tx = i * 714_285 + rng.randrange(1000)
        out.append(TimedFrame(Frame(can_id, data, extended, remote), tx,
                              tx + 100_000 + rng.randrange(50_000), SENDERS[i % 4]))
    return out


def synthetic_states(n: int) -> list[State]:
    return [
        (k * 1_000_000,
         (0.1 * math.sin(k / 700), 0.05 * math.sin(k / 300), -0.02 * math.cos(k / 300),
          1e-4 * math.cos(k / 700), 1.6e-4 * math.cos(k / 300), -7e-5 * math.sin(k / 300)),
         33.3 * math.sin(k / 300), abs(math.sin(k / 300)) > 0.99)
        for k in range(n)
    ]


def write_run(path: Path, frames: list[TimedFrame], states: list[State], **kw: Any) -> None:
    with RunLogWriter(path, chunk_size=CHUNK, **kw) as log:
        log.metadata("config", CONFIG)
        log.metadata("provenance", {"git": "deadbeef", "host": "ci"})
        for i, tf in enumerate(frames):
            log.timed_frame(tf) if i % 2 else log.frame(*tf)
            if i < len(states):
                t, s6, force, lim = states[i]
                log.plant_state(t, s6, force, lim)
            if i % 10 == 0:
                log.signals("/ctrl/command", tf.rx_ns, {"torque_nm": 0.01 * i, "force_n": -i})
                log.signals("/enc/angles", tf.rx_ns, {"theta1": 1e-3 * i, "theta2": -2e-3 * i})
        log.close({"cost": 1.25, "balanced": True, "label": "synthetic"})


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[TimedFrame], list[State]]:
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    frames, states = synthetic_frames(3000), synthetic_states(2000)
    t, s6, _, lim = states[13]
    states[13] = (t, (s6[0], math.nan, *s6[2:]), math.inf, lim)  # left out of the JSON
    write_run(path, frames, states)
    return path, frames, states


def test_frames_round_trip_bit_identical(run: tuple[Path, list[TimedFrame], list[State]]) -> None:
    path, frames, _ = run
    assert list(mcap_read.read_frames(path)) == frames


def test_every_message_validates_against_its_declared_schema(
        run: tuple[Path, list[TimedFrame], list[State]]) -> None:
    path = run[0]
    infos = mcap_read.channels(path)
    assert set(infos) == {TOPIC_FRAMES, TOPIC_STATE, "/ctrl/command", "/enc/angles"}
    for topic, info in infos.items():
        assert info.schema_encoding == "jsonschema" and info.message_encoding == "json"
        schema = json.loads(info.schema)
        jsonschema.Draft202012Validator.check_schema(schema)
        validator = jsonschema.Draft202012Validator(schema)
        count = 0
        for _, msg in mcap_read.read_topic(path, topic):
            validator.validate(msg)
            count += 1
        assert count > 0, topic


def _foxglove_parses(schema: dict[str, Any], where: str = "") -> None:
    """The rules of Foxglove's JSON-schema reader (mcap-support parseJsonSchema): objects
    with properties, each of one type named by a single string."""
    assert schema["type"] == "object", where
    for name, field in schema["properties"].items():
        kind = field["type"]
        assert kind in ("boolean", "string", "number", "integer", "object", "array"), where + name
        if kind == "object":
            _foxglove_parses(field, f"{where}{name}.")
        if kind == "array":
            assert field["items"]["type"] in ("boolean", "string", "number", "integer")


def test_every_schema_is_one_foxglove_can_parse(
        run: tuple[Path, list[TimedFrame], list[State]]) -> None:
    for info in mcap_read.channels(run[0]).values():
        _foxglove_parses(json.loads(info.schema))


def test_mcap_library_reads_the_file_with_its_index(
        run: tuple[Path, list[TimedFrame], list[State]]) -> None:
    path, frames, states = run
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert reader.get_header().profile == "dip-rig"
        topic_of = {c.id: c.topic for c in summary.channels.values()}
        counts = {topic_of[c]: n for c, n in summary.statistics.channel_message_counts.items()}
        assert counts[TOPIC_FRAMES] == len(frames) and counts[TOPIC_STATE] == len(states)
        assert len(summary.chunk_indexes) > 10
        times = [(m.log_time, m.publish_time)
                 for _, ch, m in reader.iter_messages(topics=[TOPIC_FRAMES], log_time_order=False)]
        assert times == [(tf.rx_ns, tf.tx_ns) for tf in frames]
        names = [m.name for m in reader.iter_metadata()]
        assert names == ["config", "provenance", "summary"]
    with open(path, "rb") as f:  # chunk and data-section CRCs
        records = list(StreamReader(f, validate_crcs=True).records)
    assert type(records[-1]).__name__ == "Footer"


def test_metadata_and_summary(run: tuple[Path, list[TimedFrame], list[State]]) -> None:
    path, frames, states = run
    meta = mcap_read.read_metadata(path)
    assert meta["config"] == CONFIG
    assert meta["provenance"] == {"git": "deadbeef", "host": "ci"}
    summary = meta["summary"]
    assert summary["log.frames"] == str(len(frames))
    assert summary["log.states"] == str(len(states))
    assert summary["log.exit"] == "ok"
    assert (summary["cost"], summary["balanced"], summary["label"]) == ("1.25", "true",
                                                                          "synthetic")


def test_topics_and_latencies_come_from_the_log(
        run: tuple[Path, list[TimedFrame], list[State]]) -> None:
    path, frames, _ = run
    assert mcap_read.topics(path) == {TOPIC_FRAMES: 3000, TOPIC_STATE: 2000,
                                      "/ctrl/command": 300, "/enc/angles": 300}
    assert mcap_read.frame_latencies_ns(path) == [tf.rx_ns - tf.tx_ns for tf in frames]
    one = frames[5].frame.can_id
    assert mcap_read.frame_latencies_ns(path, one) == [
        tf.rx_ns - tf.tx_ns for tf in frames if tf.frame.can_id == one]


def test_plant_state_and_signals_read_back(
        run: tuple[Path, list[TimedFrame], list[State]]) -> None:
    path, _, states = run
    got = list(mcap_read.read_topic(path, TOPIC_STATE))
    assert [t for t, _ in got] == [s[0] for s in states]
    for (_, msg), (_, s6, force, lim) in zip(got, states, strict=True):
        values = [msg[k] for k in ("x", "theta1", "theta2", "dx", "dtheta1", "dtheta2")]
        assert values == pytest.approx(s6, rel=1e-11, abs=1e-300, nan_ok=True)
        assert msg["force_n"] == pytest.approx(force if math.isfinite(force) else math.nan,
                                               rel=1e-11, nan_ok=True)
        assert msg["at_limit"] is lim
    command = list(mcap_read.read_topic(path, "/ctrl/command"))
    assert command[3][1] == {"torque_nm": pytest.approx(0.3), "force_n": -30}


@pytest.mark.parametrize("kw", [{"state_encoding": "ros1"}, {"float_digits": 17}])
def test_exact_state_options_round_trip_every_double(tmp_path: Path, kw: dict[str, Any]) -> None:
    states = synthetic_states(300)
    states[7] = (7_000_000, (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-310), 1.0, True)
    path = tmp_path / "exact.mcap"
    write_run(path, synthetic_frames(300), states, **kw)
    for (t, msg), (t0, s6, force, lim) in zip(mcap_read.read_topic(path, TOPIC_STATE), states,
                                              strict=True):
        got = [msg[k] for k in ("x", "theta1", "theta2", "dx", "dtheta1", "dtheta2", "force_n")]
        want = [*s6, force]
        assert t == t0 and msg["at_limit"] == lim
        if kw.get("state_encoding") == "ros1":  # binary doubles: bit-identical, NaN included
            assert struct.pack("<7d", *got) == struct.pack("<7d", *want)
        elif t0 == 7_000_000:  # JSON has no NaN or inf: left out, read back as NaN
            assert [math.isnan(v) for v in got] == [True, True, True, False, False, False, False]
            assert got[3:] == [0.0, 0.0, 1e-310, 1.0]
        else:
            assert got == want


def test_ros1_signals_and_states_are_the_doubles_logged_as_foxgloves_decoder_reads_them(
        tmp_path: Path) -> None:
    """``signal_encoding="ros1"``: every double back bit for bit (NaN, inf, -0.0, subnormal),
    through the rig's reader and through mcap_ros1 (Foxglove's ROS 1 decoder for MCAP, which
    parses the logged ros1msg definition on its own); a topic whose keys are no ROS 1 field
    names stays JSON and reads back the same way as before."""
    from mcap_ros1.decoder import DecoderFactory

    odd = (math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.0000000000000002, -1e308)
    sent = [(k * 1000, {"torque_nm": 0.1 * k - 0.35, "force_n": odd[k % len(odd)],
                        "enabled": float(k % 2)}) for k in range(20)]
    path = tmp_path / "ros1.mcap"
    with RunLogWriter(path, state_encoding="ros1", signal_encoding="ros1") as log:
        log.plant_state(0, odd[:6], odd[6], True)
        for t, values in sent:
            log.signals("/ctrl/command", t, values)
        log.signals("/ctrl/odd keys", 5, {"theta1.deg": 1.5, "2nd": -2.0})

    def bits(values: list[float]) -> bytes:
        return struct.pack(f"<{len(values)}d", *values)

    keys = ["torque_nm", "force_n", "enabled"]
    got = list(mcap_read.read_topic(path, "/ctrl/command"))
    assert [t for t, _ in got] == [t for t, _ in sent]
    assert [bits([m[k] for k in keys]) for _, m in got] == \
        [bits([v[k] for k in keys]) for _, v in sent]
    assert list(mcap_read.read_topic(path, "/ctrl/odd keys")) == [
        (5, {"theta1.deg": 1.5, "2nd": -2.0})]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        decoded: dict[str, tuple[Any, Any, list[Any]]] = {
            ch.topic: (summary.schemas[ch.schema_id], ch, []) for ch in summary.channels.values()}
        for _, ch, _, msg in reader.iter_decoded_messages(topics=["/ctrl/command",
                                                                   TOPIC_STATE]):
            decoded[ch.topic][2].append(msg)
    schema, channel, msgs = decoded["/ctrl/command"]
    assert (schema.name, schema.encoding, channel.message_encoding) == (
        "dip_rig/SignalsCtrlCommand", "ros1msg", "ros1")
    assert [bits([getattr(m, k) for k in keys]) for m in msgs] == \
        [bits([v[k] for k in keys]) for _, v in sent]
    (state,) = decoded[TOPIC_STATE][2]
    assert bits([state.x, state.theta1, state.theta2, state.dx, state.dtheta1, state.dtheta2,
                 state.force_n]) == bits(list(odd)) and state.at_limit is True
    schema, channel, _ = decoded["/ctrl/odd keys"]
    assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")


def indexed_messages(path: Path) -> list[tuple[int, int]]:
    """(channel id, log time) of every message, read where each chunk's message index records
    point (mcap's StreamReader for the records, lz4 and zstandard for the chunks), each entry
    checked against the message record found there."""
    import lz4.frame
    import zstandard
    found = []
    chunk = b""
    with open(path, "rb") as f:
        for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
            name = type(rec).__name__
            if name == "Chunk":
                chunk = {"zstd": zstandard.ZstdDecompressor().decompress,
                         "lz4": lz4.frame.decompress}.get(rec.compression, bytes)(rec.data)
            elif name == "MessageIndex":
                for log_time, offset in rec.records:
                    op, _, channel_id, _, at = struct.unpack_from("<BQHIQ", chunk, offset)
                    assert (op, channel_id, at) == (0x05, rec.channel_id, log_time)
                    found.append((channel_id, log_time))
    return found


@pytest.mark.parametrize("cut", ["after its log time", "after its offset"])
def test_a_message_cut_short_between_its_appends_is_not_logged(tmp_path: Path,
                                                                cut: str) -> None:
    """A KeyboardInterrupt can land between a hot path's index appends and its record's (in
    plain Python): that state is made here by hand, mid-chunk. The log then holds every other
    message, each where its index entry says, and nothing of the cut one."""
    frames = synthetic_frames(300)
    path = tmp_path / "cut.mcap"
    with RunLogWriter(path, chunk_size=CHUNK) as log:
        for tf in frames[:150]:
            log.timed_frame(tf)
        idx = log._idx[log._ch_frames]
        idx.append(123)  # the cut message's log time, ...
        if cut == "after its offset":
            idx.append(log._buf_len)  # ... and its offset; its record never came
        for tf in frames[150:]:
            log.timed_frame(tf)
    assert list(mcap_read.read_frames(path)) == frames
    frames_id = next(c.channel_id for c in mcap_read.channels(path).values()
                     if c.topic == TOPIC_FRAMES)
    assert sorted(indexed_messages(path)) == sorted((frames_id, tf.rx_ns) for tf in frames)


def test_signal_keys_come_from_either_schema_and_a_bad_one_is_named() -> None:
    from rig.logs.writer import signal_ros1_msg, signal_schema

    def info(encoding: str, schema: bytes) -> mcap_read.ChannelInfo:
        return mcap_read.ChannelInfo(3, "/ctrl/x", "ros1" if encoding == "ros1msg" else "json",
                                     "dip_rig/SignalsCtrlX", encoding, schema,
                                     {"dip_rig.kind": "signals"})

    keys = ("b", "a_2", "Z")
    assert mcap_read.signal_keys(info("ros1msg", signal_ros1_msg("/ctrl/x", keys).encode())) \
        == keys
    assert mcap_read.signal_keys(info("jsonschema", json.dumps(
        signal_schema("/ctrl/x", keys)).encode())) == keys
    for encoding, bad in (("ros1msg", b"float64 a\nint32 b\n"), ("ros1msg", b"# none\n"),
                          ("ros1msg", b"float64\n"), ("jsonschema", b"{not json"),
                          ("jsonschema", b'{"type": "object"}')):
        with pytest.raises(LogFormatError, match=r"/ctrl/x.* no usable schema"):
            mcap_read.signal_keys(info(encoding, bad))


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_other_compressions(tmp_path: Path, compression: Any) -> None:
    path = tmp_path / f"{compression}.mcap"
    frames = synthetic_frames(500)
    write_run(path, frames, synthetic_states(100), compression=compression)
    assert list(mcap_read.read_frames(path)) == frames
    with open(path, "rb") as f:
        assert type(list(StreamReader(f, validate_crcs=True).records)[-1]).__name__ == "Footer"


def test_an_exception_still_finishes_the_file(tmp_path: Path) -> None:
    path = tmp_path / "crash.mcap"
    frames = synthetic_frames(700)
    with pytest.raises(RuntimeError, match="controller blew up"), RunLogWriter(path) as log:
        for tf in frames:
            log.timed_frame(tf)
        raise RuntimeError("controller blew up")
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None  # footer and index are there
    assert mcap_read.read_metadata(path)["summary"]["log.exit"] == (
        "error: RuntimeError: controller blew up")
    assert list(mcap_read.read_frames(path)) == frames


def test_bad_calls_raise_project_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        RunLogWriter(tmp_path / "a.mcap", chunk_size=0)
    with pytest.raises(ConfigError):
        RunLogWriter(tmp_path / "b.mcap", compression="gzip")  # type: ignore[arg-type]
    log = RunLogWriter(tmp_path / "c.mcap")
    with pytest.raises(LogFormatError):
        log.frame(Frame(1, bytes(9)), 0, 0, "x")
    with pytest.raises(LogFormatError):
        log.frame(Frame(1, b""), -1, 0, "x")
    with pytest.raises(LogFormatError):
        log.frame(Frame(0x800, b""), 0, 0, "x")  # 12 bits in an 11-bit id
    with pytest.raises(LogFormatError):
        log.plant_state(0, (1.0, 2.0), 0.0, False)
    log.signals("/s", 0, {"a": 1.0})
    with pytest.raises(LogFormatError):
        log.signals("/s", 1, {"b": 1.0})
    with pytest.raises(ConfigError):
        log.signals(TOPIC_STATE, 1, {"b": 1.0})
    with pytest.raises(ConfigError):
        log.metadata("config", {"seed": 7})  # type: ignore[dict-item]
    log.frame(Frame(1, b"\x01"), 5, 6, "x")
    log.close()
    log.close()  # idempotent
    with pytest.raises(LogFormatError):
        log.frame(Frame(1, b"\x01"), 7, 8, "x")
    assert [tf.rx_ns for tf in mcap_read.read_frames(tmp_path / "c.mcap")] == [6]


# -- SIGKILL -------------------------------------------------------------------------------

_CHILD = r"""
import sys, time
from rig.bus.frames import Frame
from rig.logs.writer import RunLogWriter

path, n, chunk = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
log = RunLogWriter(path, chunk_size=chunk)
log.metadata("config", {"run": "to be killed"})
for i in range(n):
    log.frame(Frame(0x181, i.to_bytes(4, "little") + b"\xaa\xbb"), 1000 * i, 1000 * i + 250,
              "drive")
    log.plant_state(1000 * i, (1e-3 * i, 0.0, 0.0, 0.0, 0.0, 0.0), 0.5, False)
    if (i + 1) % 100 == 0:
        print("logged", i + 1, flush=True)
print("waiting", flush=True)
time.sleep(60)
"""


def test_sigkill_loses_at_most_the_open_chunk(tmp_path: Path) -> None:
    n, chunk = 1000, 8 * 1024
    killed = tmp_path / "killed.mcap"
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(killed), str(n), str(chunk)],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        progress = []
        for line in child.stdout:
            progress.append(line.split())
            if line.startswith("waiting"):
                break
        assert progress[-2] == ["logged", str(n)]
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL

    # The same run, finished, says what every message weighs and in which order it came.
    reference = tmp_path / "reference.mcap"
    with RunLogWriter(reference, chunk_size=chunk) as log:
        for i in range(n):
            log.frame(Frame(0x181, i.to_bytes(4, "little") + b"\xaa\xbb"), 1000 * i,
                      1000 * i + 250, "drive")
            log.plant_state(1000 * i, (1e-3 * i, 0.0, 0.0, 0.0, 0.0, 0.0), 0.5, False)
    with open(reference, "rb") as f:
        sizes = [31 + len(m.data) for _, _, m in make_reader(f).iter_messages(
            log_time_order=False)]
    expected = list(mcap_read.read_frames(reference))

    with pytest.raises(Exception):  # noqa: B017 - mcap's indexed reader needs the footer
        with open(killed, "rb") as f:
            make_reader(f).get_summary()
    got = list(mcap_read.read_frames(killed))
    kept = sum(mcap_read.topics(killed).values())
    assert got == expected[: len(got)]  # a prefix, bit-identical
    lost_bytes = sum(sizes[kept:])
    assert 0 < lost_bytes < chunk  # only the open chunk is gone
    assert n - len(got) <= chunk // min(sizes) + 1
    assert mcap_read.read_metadata(killed) == {"config": {"run": "to be killed"}}

    recovered = tmp_path / "recovered.mcap"
    report = mcap_read.recover(killed, recovered)
    # Chunks are written whole, so the killed file ends at a record boundary.
    assert not report.source_complete and report.bytes_lost == 0
    assert report.bytes_kept == killed.stat().st_size
    assert (report.messages, report.frames, report.metadata_records) == (kept, len(got), 1)
    with open(recovered, "rb") as f:
        reader = make_reader(f)
        stats = reader.get_summary().statistics  # type: ignore[union-attr]
        assert stats is not None and stats.message_count == kept
    assert list(mcap_read.read_frames(recovered)) == got
    meta = mcap_read.read_metadata(recovered)
    assert meta["config"] == {"run": "to be killed"}
    assert meta["recovery"]["messages"] == str(kept)


def test_a_file_cut_inside_a_chunk_reads_to_the_last_complete_one(
        run: tuple[Path, list[TimedFrame], list[State]], tmp_path: Path) -> None:
    path, frames, _ = run
    chunk_at, _ = _chunk_offsets(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: chunk_at + 100])
    got = list(mcap_read.read_frames(cut))
    assert 0 < len(got) < len(frames) and got == frames[: len(got)]
    report = mcap_read.recover(cut, tmp_path / "cut-recovered.mcap")
    assert (report.bytes_kept, report.bytes_lost) == (chunk_at, 100)
    assert list(mcap_read.read_frames(tmp_path / "cut-recovered.mcap")) == got


def test_recover_of_a_complete_log_keeps_everything(
        run: tuple[Path, list[TimedFrame], list[State]], tmp_path: Path) -> None:
    path, frames, _ = run
    report = mcap_read.recover(path, tmp_path / "copy.mcap")
    assert report.source_complete and report.bytes_lost == 0
    assert report.frames == len(frames)
    assert mcap_read.topics(tmp_path / "copy.mcap") == mcap_read.topics(path)
    with pytest.raises(ConfigError):
        mcap_read.recover(path, path)


# -- damage and foreign files --------------------------------------------------------------

def _chunk_offsets(path: Path) -> tuple[int, int]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    index = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    return index.chunk_start_offset, min(index.message_index_offsets.values())


def _flip(src: Path, dst: Path, at: int) -> Path:
    data = bytearray(src.read_bytes())
    data[at] ^= 0x5A
    dst.write_bytes(bytes(data))
    return dst


def _read_all(path: Path) -> None:
    list(mcap_read.read_frames(path))


def test_a_damaged_chunk_raises_log_format_error(
        run: tuple[Path, list[TimedFrame], list[State]], tmp_path: Path) -> None:
    chunk_at, _ = _chunk_offsets(run[0])
    bad = _flip(run[0], tmp_path / "bad-chunk.mcap", chunk_at + 200)
    with pytest.raises(LogFormatError, match="corrupt") as err:
        _read_all(bad)
    assert err.value.__cause__ is not None


def test_damage_outside_chunks_fails_the_data_section_crc(
        run: tuple[Path, list[TimedFrame], list[State]], tmp_path: Path) -> None:
    _, index_at = _chunk_offsets(run[0])
    bad = _flip(run[0], tmp_path / "bad-index.mcap", index_at + 20)
    with pytest.raises(LogFormatError, match="CRC"):
        _read_all(bad)


def test_a_corrupt_record_length_is_not_taken_for_a_cut(
        run: tuple[Path, list[TimedFrame], list[State]], tmp_path: Path) -> None:
    chunk_at, _ = _chunk_offsets(run[0])
    bad = _flip(run[0], tmp_path / "bad-length.mcap", chunk_at + 6)  # high byte of length
    with pytest.raises(LogFormatError, match="finished file"):
        _read_all(bad)


@pytest.mark.parametrize("content", [
    random.Random(3).randbytes(5000),
    b"",
    b"(0.000100) vcan0 123#DEADBEEF\n",
    b"\x89MCAP0\r\n\x01\x05",
])
def test_files_that_are_not_mcap_raise_log_format_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "junk.mcap"
    path.write_bytes(content)
    for read in (_read_all, mcap_read.read_metadata, mcap_read.topics):
        with pytest.raises(LogFormatError):
            read(path)
    with pytest.raises(LogFormatError):
        mcap_read.recover(path, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_an_mcap_of_another_kind_raises_log_format_error(tmp_path: Path) -> None:
    ros = tmp_path / "ros.mcap"
    with open(ros, "wb") as f:
        w = McapLibWriter(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("std_msgs/String", "ros2msg", b"string data")
        w.add_message(w.register_channel("/chatter", "cdr", sid), 1, b"\0\1\0\0", 1)
        w.finish()
    with pytest.raises(LogFormatError, match="profile 'ros2'"):
        _read_all(ros)

    no_frames = tmp_path / "no-frames.mcap"
    w2 = McapFileWriter(no_frames, profile="dip-rig")
    w2.add_message(w2.register_channel("/other", "json", 0, {}), 1, 1, b"{}")
    w2.finish()
    with pytest.raises(LogFormatError, match="/can/frames"):
        _read_all(no_frames)


def test_an_absent_topic_raises_log_format_error(
        run: tuple[Path, list[TimedFrame], list[State]]) -> None:
    with pytest.raises(LogFormatError, match="no topic"):
        list(mcap_read.read_topic(run[0], "/absent"))


# -- a flipped bit loses one chunk, no more -------------------------------------------------

def _chunks_by_mcap(path: Path) -> list[tuple[int, int, list[tuple[int, int]]]]:
    """(start offset, record length, [(channel, sequence) of its messages]) of every chunk,
    by mcap's own readers on the intact file: independent of rig.logs.reader."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = []
    for index in summary.chunk_indexes:
        with open(path, "rb") as f:
            f.seek(index.chunk_start_offset)
            (chunk,) = [r for r in StreamReader(f, skip_magic=True, emit_chunks=True).records
                        if isinstance(r, Chunk)][:1]
        msgs = [(r.channel_id, r.sequence) for r in breakup_chunk(chunk, validate_crc=True)
                if isinstance(r, Message)]
        out.append((index.chunk_start_offset, index.chunk_length, msgs))
    return out


@pytest.mark.parametrize("where", ["payload", "length"])
@pytest.mark.parametrize("which", ["middle", "last"])
def test_recover_keeps_every_chunk_but_the_one_with_a_flipped_bit(
        run: tuple[Path, list[TimedFrame], list[State]], tmp_path: Path, where: str,
        which: str) -> None:
    path, frames, _ = run
    chunks = _chunks_by_mcap(path)
    assert len(chunks) >= 5
    k = len(chunks) // 2 if which == "middle" else len(chunks) - 1
    start, length, lost = chunks[k]
    at = start + length // 2 if where == "payload" else start + 6  # length's high byte
    bad = _flip(path, tmp_path / "flipped.mcap", at)
    with pytest.raises(LogFormatError):  # the plain readers still refuse damage
        _read_all(bad)

    fixed = tmp_path / "fixed.mcap"
    report = mcap_read.recover(bad, fixed)
    assert (report.chunks, report.chunks_lost) == (len(chunks) - 1, 1)
    kept_msgs = [m for i, (_, _, msgs) in enumerate(chunks) if i != k for m in msgs]
    assert report.messages == len(kept_msgs)
    frames_ch = {c.topic: c.id for c in make_reader(open(path, "rb")).get_summary()
                 .channels.values()}[TOPIC_FRAMES]  # type: ignore[union-attr]
    lost_frames = {seq for ch, seq in lost if ch == frames_ch}
    assert lost_frames
    expected = [tf for i, tf in enumerate(frames, start=1) if i not in lost_frames]
    assert list(mcap_read.read_frames(fixed)) == expected
    with open(fixed, "rb") as f:  # a clean file for mcap too, CRCs and all
        assert len(list(StreamReader(f, validate_crcs=True).records)) > 0
    meta = mcap_read.read_metadata(fixed)
    assert meta["summary"]["label"] == "synthetic"  # written after the last chunk: kept
    assert meta["recovery"]["chunks_lost"] == "1"


def _rewrite_first_chunk(src: Path, dst: Path, damage: Any) -> None:
    """``src`` (written uncompressed) with its first chunk's records passed through ``damage``
    and the chunk's length and CRC made to match again: damage only the record layout shows."""
    data = bytearray(src.read_bytes())
    at = 8  # after the magic, record by record to the first chunk
    while True:
        op, length = struct.unpack_from("<BQ", data, at)
        if op == 0x06:
            break
        at += 9 + length
    body = at + 9
    comp_len = struct.unpack_from("<I", data, body + 28)[0]
    records_at = body + 32 + comp_len + 8
    records = damage(bytes(data[records_at:at + 9 + length]))
    head = bytearray(data[body:body + 32 + comp_len])
    struct.pack_into("<QI", head, 16, len(records), zlib.crc32(records))
    chunk = bytes(head) + struct.pack("<Q", len(records)) + records
    dst.write_bytes(bytes(data[:at]) + struct.pack("<BQ", 6, len(chunk)) + chunk
                    + bytes(data[at + 9 + length:]))


def _message_at(records: bytes, k: int) -> int:
    """Offset of the k-th message record in a chunk's records."""
    pos = seen = 0
    while True:
        op, length = struct.unpack_from("<BQ", records, pos)
        if op == 0x05:
            if seen == k:
                return pos
            seen += 1
        pos += 9 + length


def _set_length(records: bytes, at: int, length: int) -> bytes:
    return records[:at + 1] + struct.pack("<Q", length) + records[at + 9:]


@pytest.mark.parametrize("damage, cause", [
    (lambda r: _set_length(r, _message_at(r, 3), len(r)), "runs past its chunk's end"),
    (lambda r: _set_length(r, _message_at(r, 3), 10), "message record of 10 bytes"),
    (lambda r: r[:_message_at(r, 3) + 9] + struct.pack("<H", 999)
     + r[_message_at(r, 3) + 11:], "channel 999, never defined"),
])
def test_a_chunk_whose_records_do_not_fit_it_is_corrupt(tmp_path: Path, damage: Any,
                                                        cause: str) -> None:
    path = tmp_path / "plain.mcap"
    frames = synthetic_frames(300)
    write_run(path, frames, synthetic_states(100), compression="none")
    _rewrite_first_chunk(path, tmp_path / "same.mcap", lambda r: r)
    assert list(mcap_read.read_frames(tmp_path / "same.mcap")) == frames  # the helper is exact
    bad = tmp_path / "bad.mcap"
    _rewrite_first_chunk(path, bad, damage)
    with pytest.raises(LogFormatError, match="corrupt") as err:
        _read_all(bad)
    assert cause in str(err.value)


def _frames_log(path: Path, payloads: list[bytes]) -> Path:
    w = McapFileWriter(path, profile="dip-rig")
    channel = w.register_channel(TOPIC_FRAMES, "json", 0, {})
    for i, data in enumerate(payloads):
        w.add_message(channel, i + 1, i + 1, data)
    w.finish()
    return path


_FRAME_FIELDS = {"header": {"stamp": {"sec": 0, "nsec": 5}, "frame_id": ""}, "id": 0x181,
                 "is_rtr": False, "is_extended": False, "is_error": False, "sender": "drive",
                 "dlc": 2, "data": [7, 1, 0, 0, 0, 0, 0, 0], "tx_ns": 4, "rx_ns": 5}


@pytest.mark.parametrize("dump", [
    lambda d: json.dumps(d, separators=(",", ":")),  # as the rig writes them
    lambda d: json.dumps(d, indent=2),  # another writer's layout
    lambda d: " \n" + json.dumps(dict(reversed(d.items()))) + "\t\n",  # whitespace around
])
def test_frames_read_back_whatever_the_json_layout(tmp_path: Path, dump: Any) -> None:
    path = _frames_log(tmp_path / "layout.mcap", [dump(_FRAME_FIELDS).encode()] * 3)
    expected = TimedFrame(Frame(0x181, b"\x07\x01"), 4, 5, "drive")
    assert list(mcap_read.read_frames(path)) == [expected] * 3


@pytest.mark.parametrize("payload", [
    b"", b"   ", b"{", b"{}{}", b'{"id": 1} x', b"[1, 2]", b"\xff{}", b'{"id": NaN',
])
def test_a_frame_that_is_no_json_object_raises_log_format_error(tmp_path: Path,
                                                               payload: bytes) -> None:
    good = json.dumps(_FRAME_FIELDS).encode()
    path = _frames_log(tmp_path / "bad.mcap", [good, payload, good])
    with pytest.raises(LogFormatError, match=r"message 2|frame 2"):
        list(mcap_read.read_frames(path))
