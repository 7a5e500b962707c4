"""The logging hot path: rig.logs.writer against mcap's own ``mcap.writer.Writer``, side by side.

    .venv/bin/python benchmarks/bench_log.py

The rig's message mix at 1 kHz: per plant step one ``/plant/state`` (packed ROS 1, as
``run_episode`` logs it) and on average 1.4 CAN frames (JSON ``can_msgs/Frame``), 64 KiB zstd
chunks, to a file. Rows:

- ``RunLogWriter``: what the rig calls (``frame``, ``plant_state``), message encoding included;
- ``RunLogWriter, chunk CRC off``: the same without the MCAP chunk CRC32 (the codec checksum
  alone, as before the chunk CRC was turned on);
- ``mcap Writer``: the same message bytes, encoded with the same cached templates, then
  ``mcap.writer.Writer.add_message``: what the rig would pay on mcap's writer;
- the two ``add_message`` rows: framing, indexing and compression alone, prebuilt bytes.

Ratios are to ``RunLogWriter``. The hand writer stays only while it beats mcap's by a clear
factor on the first rows (README: "why a writer of our own").
"""

from __future__ import annotations

import os
import struct
import tempfile

from _timing import best_of, table
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from rig.bus.frames import Frame
from rig.logs.writer import STATE_ROS1, McapFileWriter, RunLogWriter

STEPS = 20_000  # 20 s of a 1 kHz run
CHUNK = 64 * 1024
FRAMES = [Frame(0x181 + (i % 4), bytes(range(i % 9)), False, False) for i in range(7)]
SENDERS = ("drive", "encoder1", "encoder2", "controller")


def _mix() -> list[tuple[int, int]]:
    """(step, frames this step): 7 frames every 5 steps, 1.4 a step."""
    return [(k, (2 if k % 5 < 2 else 1) if k % 5 < 4 else 1) for k in range(STEPS)]


MIX = _mix()
N_MESSAGES = sum(1 + n for _, n in MIX)


def ours(path: str, *, chunk_crc: bool = True) -> None:
    log = RunLogWriter(path, chunk_size=CHUNK, state_encoding="ros1")
    log._chunk_crc = chunk_crc
    state = (0.01, 0.02, -0.01, 0.0, 0.1, -0.1)
    for k, n in MIX:
        t = k * 1_000_000
        log.plant_state(t, state, 1.5, False)
        for j in range(n):
            f = FRAMES[(k + j) % 7]
            log.frame(f, t + j * 1000, t + j * 1000 + 250_000, SENDERS[j % 4])
    log.close()


def _frame_json(f: Frame, tx: int, rx: int, sender: str) -> bytes:
    data = ",".join(str(b) for b in f.data + bytes(8 - len(f.data)))
    return (f'{{"header":{{"stamp":{{"sec":{rx // 1_000_000_000},"nsec":{rx % 1_000_000_000}}},'
            f'"frame_id":"can0"}},"id":{f.can_id},"is_rtr":false,"is_extended":false,'
            f'"is_error":false,"sender":"{sender}","dlc":{len(f.data)},"data":[{data}],'
            f'"tx_ns":{tx},"rx_ns":{rx}}}').encode()


def theirs(path: str) -> None:
    """mcap's Writer, the message bytes from templates cached per frame (as ours caches)."""
    with open(path, "wb") as fh:
        w = McapWriter(fh, chunk_size=CHUNK, compression=CompressionType.ZSTD)
        w.start(profile="dip-rig", library="bench")
        fs = w.register_schema("dip_rig/CanFrame", "jsonschema", b"{}")
        ss = w.register_schema("dip_rig/PlantState", "ros1msg", b"float64 x")
        ch_f = w.register_channel("/can/frames", "json", fs)
        ch_s = w.register_channel("/plant/state", "ros1", ss)
        pack = STATE_ROS1.pack
        state = (0.01, 0.02, -0.01, 0.0, 0.1, -0.1)
        seq_f = seq_s = 0
        for k, n in MIX:
            t = k * 1_000_000
            seq_s += 1
            w.add_message(ch_s, t, pack(*state, 1.5, False), t, seq_s)
            for j in range(n):
                f = FRAMES[(k + j) % 7]
                tx, rx = t + j * 1000, t + j * 1000 + 250_000
                seq_f += 1
                w.add_message(ch_f, rx, _frame_json(f, tx, rx, SENDERS[j % 4]), tx, seq_f)
        w.finish()


PAYLOAD = _frame_json(FRAMES[3], 0, 250_000, "drive")


def ours_raw(path: str) -> None:
    w = McapFileWriter(path, profile="dip-rig", chunk_size=CHUNK)
    ch = w.register_channel("/can/frames", "json", 0, {})
    for i in range(N_MESSAGES):
        w.add_message(ch, i * 1000, i * 1000, PAYLOAD)
    w.finish()


def theirs_raw(path: str) -> None:
    with open(path, "wb") as fh:
        w = McapWriter(fh, chunk_size=CHUNK, compression=CompressionType.ZSTD)
        w.start(profile="dip-rig", library="bench")
        ch = w.register_channel("/can/frames", "json", 0)
        for i in range(N_MESSAGES):
            w.add_message(ch, i * 1000, PAYLOAD, i * 1000, i)
        w.finish()


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="bench-log-") as tmp:
        out = os.path.join(tmp, "run.mcap")
        # mcap's writer does not pack messages, ours does not JSON-format like theirs:
        # check the encodings cost the same, so only the writers differ between rows.
        f = FRAMES[3]
        enc = best_of(lambda: [_frame_json(f, 0, 250_000, "drive") for _ in range(N_MESSAGES)])

        def us(fn: object, *a: object, **kw: object) -> float:
            return best_of(lambda: fn(out, *a, **kw), repeats=3) / N_MESSAGES * 1e6  # type: ignore[operator]

        base = us(ours)
        rows = [
            ("RunLogWriter (frame, plant_state)", base, "the rig's hot path"),
            ("RunLogWriter, chunk CRC off", us(ours, chunk_crc=False), "codec checksum only"),
            ("mcap Writer.add_message + JSON template", us(theirs), "same bytes, uncached JSON"),
            ("  of which: the JSON template alone", enc / N_MESSAGES * 1e6, "encoding cost"),
            ("McapFileWriter.add_message (prebuilt)", us(ours_raw), "framing only"),
            ("mcap Writer.add_message (prebuilt)", us(theirs_raw), "framing only"),
        ]
    print(f"{N_MESSAGES} messages ({STEPS} plant steps, 1.4 frames a step), zstd, "
          f"{CHUNK // 1024} KiB chunks, struct {struct.calcsize('<7d?')} B states")
    table(rows, base, unit="us/message")


if __name__ == "__main__":
    main()
