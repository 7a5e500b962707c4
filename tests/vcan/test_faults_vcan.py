"""The fault manipulator (rig.bus.faults) in real time on a real SocketCAN vcan: every fault
kind, each injected fault an event in the MCAP log, the summary's counts the log's, and the
reaction the CANopen profiles ask for where the fault calls for one.

Five short runs in one process (``simulate --realtime --one-process``: every frame crosses the
kernel, and User-Mode Linux's one CPU is not split between two processes), one per reaction
or set of faults whose effects stay apart, and one run of two processes (the launcher), for
the faults shared between the sides. The runs go on to their duration after a fall
(``--fall-angle 1e6`` on a long track), so that no fault window meets the end of the run.

Reaction times are measured from the log's own timestamps and held to the configured limits
(RigConfig: the drive's RPDO / SYNC consumers 3 periods, the controller's feedback timeout 2,
5 ms periods). A node's decision is an event at its timer's due time, on the kernel's rx
times of the frames before it: that holds to the limit exactly. What the decision put on the
wire (an EMCY, a quick-stop RPDO) is sent when the runner got round to it, which a stall of
the guest delays: those get :data:`WIRE_MARGIN_NS`.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, replace
from itertools import pairwise
from pathlib import Path
from typing import Any

import pytest
from canopen.emcy import EmcyConsumer
from rig_run import CONTROLLER

from cosim.virtual.episode import EpisodeConfig
from rig.bus.config import BusOptions
from rig.bus.frames import TimedFrame
from rig.bus.vcan import kernel_has_can, vcan_down
from rig.cli.launcher import RealtimeRun, run_realtime_processes
from rig.cli.main import main
from rig.logs.reader import read_frames, read_topic
from rig.plant_params import PlantParams
from rig.rig_config import RigConfig

pytestmark = [pytest.mark.vcan, pytest.mark.realtime]

REPO = Path(__file__).resolve().parents[2]
RIG = RigConfig()
PERIOD_NS = RIG.control_period_ns
AT_S = 1.0  # when the faults start, from the network's start (the first NMT START)
AT_NS = round(AT_S * 1e9)
DURATION_S = 2.5
#: The drive's consumer time for a silent controller: its RPDO and SYNC watchdogs.
CONSUMER_NS = min(RIG.rpdo_timeout_periods, RIG.sync_timeout_periods) * PERIOD_NS
#: How much later than its decision a node's answer may reach the wire. Measured in these
#: runs: 0.3-1.6 ms (an EMCY after a malformed RPDO: median 0.15, max 5.3 ms of 238); the rest
#: is for a stall of the guest at that moment, 10-50 ms at a time on a loaded host (longer
#: ones, up to 0.2 s in one process, were seen too, none at a reaction in 18 runs).
WIRE_MARGIN_NS = 50_000_000
# CiA 402 controlword "quick stop": bits 7, 2, 1 = 0, 0, 1 (bit 0 either)
_QUICK_STOP_MASK, _QUICK_STOP = 0b1000_0110, 0b0000_0010
# CiA 301 heartbeat states: boot-up, stopped, operational, pre-operational
_NMT_STATES = {0x00, 0x04, 0x05, 0x7F}
_EMCY = {0x081, 0x082, 0x083}


@dataclass(frozen=True)
class FaultRun:
    summary: dict[str, Any]
    log: Path
    faults: tuple[str, ...]

    @property
    def frames(self) -> list[TimedFrame]:
        return list(read_frames(self.log))

    def events(self, source: str | None = None, kind: str | None = None) -> list[dict]:
        return [m for _, m in read_topic(self.log, "/events")
                if (source is None or m["source"] == source)
                and (kind is None or m["kind"] == kind)]

    @property
    def fault_time_0(self) -> int:
        """Run time (ns) the fault times count from: the first NMT START on the bus."""
        return next(tf.rx_ns for tf in self.frames
                    if tf.frame.can_id == 0x000 and tf.frame.data[:1] == b"\x01")

    def first(self, kind: str) -> int:
        """Run time (ns) of the first injected fault of ``kind``."""
        return min(e["t_ns"] for e in self.events("faults", kind))

    def began(self, kind: str) -> int:
        """Run-clock time (ns) the layer first applied a fault of ``kind`` (an event's own
        time is that of the handler it came from, which a late wake-up ran later)."""
        return min(e["clock_ns"] for e in self.events("faults", kind))


def _needs_vcan() -> None:
    # module scope comes before conftest's per-test skip: check the same here
    if not kernel_has_can() or os.geteuid() != 0:
        pytest.skip("needs kernel CAN and root: run tests/test_uml_vcan.py (User-Mode Linux)")


@pytest.fixture(scope="module")
def channel() -> Iterator[str]:
    _needs_vcan()
    name = f"vft{os.getpid() % 100_000}"
    assert main(["vcan", "up", "--channel", name, "--no-verify"]) == 0  # no delay
    try:
        yield name
    finally:
        vcan_down(name)


def _simulate(channel: str, out: Path, *faults: str, duration_s: float = DURATION_S,
              options: tuple[str, ...] = ()) -> FaultRun:
    """``dip-rig simulate --realtime --one-process`` with ``faults`` (a process of its own:
    it asks for SCHED_FIFO).

    The run goes on after a fall, and its controller enables the drive again after a safe
    stop (``--reenable``): a stall of the guest before the fault may have stopped the rig
    (the supervision's answer to late feedback), and the fault must still find the torque on.
    ``options``: more of simulate's options.
    """
    log = out / "run.mcap"
    argv = [sys.executable, "-m", "rig.cli", "simulate", "--realtime", "--one-process",
            "--channel", channel, "--lqr", "--duration", str(duration_s), "--seed", "1",
            "--json", "--out", str(log), *(a for f in faults for a in ("--fault", f)),
            "--fall-angle", "1e6", "--param", "track_limit=1000", "--reenable", *options]
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=300,
                          check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    return FaultRun(json.loads(done.stdout), log, faults)


def _emcys(frames: list[TimedFrame], after_ns: int) -> list[tuple[int, int, int]]:
    """(rx ns, COB-ID, error code) of the EMCYs received after ``after_ns``, decoded by the
    canopen library's EMCY consumer."""
    out = []
    for tf in frames:
        if tf.frame.can_id in _EMCY and tf.rx_ns >= after_ns:
            consumer = EmcyConsumer()
            consumer.on_emcy(tf.frame.can_id, tf.frame.data, tf.rx_ns)
            out.append((tf.rx_ns, tf.frame.can_id, consumer.log[0].code))
    return out


def _quick_stop(frames: list[TimedFrame], after_ns: int) -> TimedFrame:
    """The controller's first quick-stop RPDO1 received after ``after_ns``."""
    for tf in frames:
        if (tf.sender == "controller" and tf.frame.can_id == 0x201 and tf.rx_ns >= after_ns
                and int.from_bytes(tf.frame.data[:2], "little") & _QUICK_STOP_MASK
                == _QUICK_STOP):
            return tf
    raise AssertionError("the controller never quick-stopped the drive")


def _faults_are_logged(run: FaultRun, kinds: set[str]) -> Counter[str]:
    """Each injected fault is an event of its spec's kind, the summary counts them as the log
    has them, and the same holds for the frames the nodes rejected. The counts by kind."""
    events = run.events("faults")
    counted = Counter(e["kind"] for e in events)
    assert set(counted) == kinds, counted
    assert all(e["spec"].partition(":")[0] == e["kind"] for e in events)
    safety = run.summary["safety"]
    assert safety["faults"] == {"specs": list(run.faults), "injected": dict(counted)}
    rejected = run.events(kind="rejected")
    assert {e["source"] for e in rejected} == set(safety["rejected"])
    for node, reasons in safety["rejected"].items():
        assert Counter(e["reason"] for e in rejected if e["source"] == node) == reasons
    # the frames the injector sent are the log's frames from it, one per event
    injected = sum(counted[k] for k in ("spoof", "babble", "fuzz"))
    logged = sum(1 for tf in run.frames if tf.sender == "faults")
    runner = run.summary["realtime"].get("both") or run.summary["realtime"].get("drive") or {}
    assert logged == injected, (logged, injected, {k: runner.get(k) for k in (
        "unconfirmed", "foreign")}, _stalls(run))  # unconfirmed: echoes the kernel dropped
    return counted


def _stalls(run: FaultRun) -> str:
    """The stalls of the guest the log holds (late wake-ups of the loop), for a message."""
    woke: dict[int, tuple[int, float]] = {}  # one stall makes several SYNCs late: by wake-up
    for e in run.events(kind="overrun"):
        wake = round(e["t_ns"] / 1e6 + e["late_ms"])
        if e["late_ms"] >= 5.0 and e["late_ms"] > woke.get(wake, (0, 0.0))[1]:
            woke[wake] = (e["t_ns"], e["late_ms"])
    return "stalls of the loop: " + (", ".join(
        f"{late:.0f} ms at {t / 1e9:.3f} s" for t, late in sorted(woke.values())) or "none")


_TIMEOUTS = ("feedback missing", "SYNC lost", "RPDO1 lost")
_AFTER_A_STOP = ("EMCY 0x8100 from 0x081", "EMCY 0x8250 from 0x081", "drive left Operation")


def _stalled_during(run: FaultRun, stop: dict[str, Any]) -> bool:
    """Whether the loop woke a period or more late while the cause of ``stop`` lasted."""
    return any(e["late_ms"] * 1e6 >= PERIOD_NS and e["t_ns"] <= stop["t_ns"]
               and e["t_ns"] + e["late_ms"] * 1e6 >= stop["since_ns"]
               for e in run.events(kind="overrun"))


def _first_stop(run: FaultRun, node: str, after_ns: int) -> dict[str, Any]:
    """``node``'s first safe stop at or after ``after_ns`` (an earlier one: a stall's)."""
    stops = [s for s in run.summary["safety"]["safe_stops"].get(node, [])
             if s["t_ns"] >= after_ns]
    assert stops, f"no safe stop by {node} after the fault; {_stalls(run)}"
    return stops[0]


def _torque_off_at(run: FaultRun, after_ns: int) -> int:
    """Plant time (run ns) from which the force stays 0, after it was on at ``after_ns``."""
    states = [(t, m["force_n"]) for t, m in read_topic(run.log, "/plant/state")
              if t >= after_ns]
    assert states and states[0][1] != 0.0, (f"the torque was off when the fault began (a "
                                            f"stall had stopped the rig?); {_stalls(run)}")
    on = [t for t, force in states if force != 0.0]
    later = [t for t, _ in states if t > on[-1]]
    assert later, "the torque never went off"
    return later[0]


def _silence_reaction(run: FaultRun, silent: str, stopper: str
                      ) -> tuple[int, list[TimedFrame], int, dict[str, Any]]:
    """A silence of ``silent`` and ``stopper``'s answer: when the silence began (run ns), the
    log's frames, when the plant's force went off for good, and ``stopper``'s safe stop."""
    start, frames = _silenced(run, silent)
    off = _torque_off_at(run, start)  # the plant's force, at the decision
    return start, frames, off, _first_stop(run, stopper, start)


def _silenced(run: FaultRun, node: str) -> tuple[int, list[TimedFrame]]:
    """When ``node`` went silent (run ns) and the log's frames: it sent none after that."""
    _faults_are_logged(run, {"silence"})
    start = run.began("silence")
    frames = run.frames
    assert not any(tf.sender == node and tf.tx_ns >= start for tf in frames)
    return start, frames


# --- controller silence: the drive's consumers take the torque off --------------------------
@pytest.fixture(scope="module")
def controller_silent(channel: str, tmp_path_factory: pytest.TempPathFactory) -> FaultRun:
    return _simulate(channel, tmp_path_factory.mktemp("silent-controller"),
                     f"silence:node=controller,at={AT_S}")


def test_controller_silence_takes_the_torque_off(controller_silent: FaultRun) -> None:
    start, frames, off, stop = _silence_reaction(controller_silent, "controller", "drive")
    limit = CONSUMER_NS + 2 * PERIOD_NS
    assert stop["cause"] in ("SYNC lost", "RPDO1 lost"), stop
    assert stop["t_ns"] - start <= limit, stop  # the drive's decision
    assert off - start <= limit
    # and its EMCY on the wire
    code = {"SYNC lost": 0x8100, "RPDO1 lost": 0x8250}[stop["cause"]]
    rx, cob, got = _emcys(frames, start)[0]
    assert (cob, got) == (0x081, code)
    assert rx - start <= limit + WIRE_MARGIN_NS, (rx - start) / 1e6


# --- encoder silence: the controller quick-stops the drive -----------------------------------
@pytest.fixture(scope="module")
def encoder_silent(channel: str, tmp_path_factory: pytest.TempPathFactory) -> FaultRun:
    # The controller's feedback watch is the one judged. In one process a stall of the guest
    # holds back the SYNCs with the feedback, so the controller is owed nothing for it, but
    # the drive's RPDO / SYNC watches (3 periods) take the torque off on any stall over 15 ms,
    # and one just before the fault (17 ms, 20 ms before it, seen in CI) leaves the torque off
    # when the fault begins: here they allow 100 ms.
    return _simulate(channel, tmp_path_factory.mktemp("silent-encoder"),
                     f"silence:node=encoder_lower,at={AT_S}",
                     options=("--rpdo-timeout", "20", "--sync-timeout", "20"))


def test_encoder_silence_quick_stops_the_drive_within_three_periods(encoder_silent: FaultRun
                                                                    ) -> None:
    run = encoder_silent
    start, frames, off, stop = _silence_reaction(run, "encoder_lower", "controller")
    assert stop["cause"] == "feedback missing", stop
    # decided within 3 control periods counted as the watch counts them, in SYNCs sent: a
    # stall of the guest inside the window delays SYNC and decision alike (the producer
    # skips what it missed), so the wall time may say more, by the stall
    quick_stop = _quick_stop(frames, start)
    rx = quick_stop.rx_ns
    syncs = [tf for tf in frames if tf.frame.can_id == 0x080 and tf.sender == "controller"
             and start <= tf.tx_ns < quick_stop.tx_ns]
    assert len(syncs) <= 3, (len(syncs), stop, _stalls(run))
    assert rx - start <= 3 * PERIOD_NS + WIRE_MARGIN_NS, (rx - start) / 1e6
    assert off - start <= 3 * PERIOD_NS + WIRE_MARGIN_NS  # the quick stop's rx at the drive


# --- malformed RPDOs: refused, answered by EMCY 0x8210 / 0x8220 ------------------------------
@pytest.fixture(scope="module")
def malformed(channel: str, tmp_path_factory: pytest.TempPathFactory) -> FaultRun:
    return _simulate(channel, tmp_path_factory.mktemp("malformed"),
                     f"malformed:id=0x201,at={AT_S},for=0.1")


def test_a_malformed_rpdo_is_refused_and_answered_by_emcy(malformed: FaultRun) -> None:
    run = malformed
    counted = _faults_are_logged(run, {"malformed"})
    frames = run.frames
    bad = [tf for tf in frames if tf.sender == "controller" and tf.frame.can_id == 0x201
           and len(tf.frame.data) != 4]
    assert len(bad) == counted["malformed"] >= 10  # one per period for 0.1 s
    refused = {(e["t_ns"], e["data"]) for e in run.events("drive", "rejected")
               if e["can_id"] == 0x201}
    assert refused == {(tf.rx_ns, tf.frame.data.hex()) for tf in bad}
    assert sum(run.summary["safety"]["rejected"]["drive"].values()) == len(bad)
    # CiA 301: each answered on the wire, 0x8210 for a short PDO, 0x8220 for a long one
    emcys = [(rx, code) for rx, cob, code in _emcys(frames, run.first("malformed"))
             if cob == 0x081]
    for tf in bad:
        code = 0x8210 if len(tf.frame.data) < 4 else 0x8220
        answer = [rx for rx, c in emcys if c == code and rx >= tf.rx_ns]
        assert answer and answer[0] - tf.rx_ns <= WIRE_MARGIN_NS, (tf, emcys)
    assert any(len(tf.frame.data) < 4 for tf in bad)  # the seed gives both kinds
    # and the controller quick-stops the drive on such an EMCY (the first it gets while the
    # drive is enabled: a stall may have stopped it first)
    stops = [stop for stop in run.summary["safety"]["safe_stops"].get("controller", [])
             if stop["cause"].startswith(("EMCY 0x8210", "EMCY 0x8220"))]
    assert stops, (run.summary["safety"]["safe_stops"], _stalls(run))
    at = stops[0]["t_ns"]  # the EMCY's rx
    assert _quick_stop(frames, at).rx_ns - at <= PERIOD_NS + WIRE_MARGIN_NS


# --- spoofed and fuzzed frames: every applied command the controller's or reported forged ----
@pytest.fixture(scope="module")
def forged(channel: str, tmp_path_factory: pytest.TempPathFactory) -> FaultRun:
    return _simulate(channel, tmp_path_factory.mktemp("forged"),
                     f"spoof:id=0x201,rate=20,at={AT_S},for=1", f"fuzz:rate=100,at={AT_S},for=1")


def test_spoofed_commands_are_reported_and_fuzz_ends_nothing(forged: FaultRun) -> None:
    run = forged
    counted = _faults_are_logged(run, {"spoof", "fuzz"})
    assert counted["spoof"] == 20  # 20/s for 1 s, on the injector's own timer
    assert 70 <= counted["fuzz"] <= 130  # 100/s on average, random gaps
    assert run.summary["sim_time_s"] >= DURATION_S - 0.01  # no frame ended the run
    # the commands the drive applied that the controller did not send: the injector's
    # well-formed standard RPDO1s that the drive did not refuse
    refused = {(e["t_ns"], e["data"]) for e in run.events("drive", "rejected")}
    applied = [tf for tf in run.frames if tf.sender == "faults" and tf.frame.can_id == 0x201
               and not tf.frame.is_extended and not tf.frame.is_remote
               and (tf.rx_ns, tf.frame.data.hex()) not in refused]
    assert applied and run.summary["safety"]["forged_commands"] == len(applied)


# --- faults the rig rides out: drop, delay, corrupt, duplicate, babble ------------------------
HARMLESS_AT_S = 0.5
HARMLESS = (f"drop:id=0x702,p=0.5,at={HARMLESS_AT_S},for=1",  # encoder heartbeat: not consumed
            f"delay:id=0x701,s=0.02,at={HARMLESS_AT_S},for=1",  # drive heartbeat, 20 ms late
            f"corrupt:id=0x703,at={HARMLESS_AT_S},for=1",  # encoder heartbeat, one bit flipped
            f"duplicate:id=0x181,at={HARMLESS_AT_S},for=0.1",  # drive TPDO1 twice
            f"babble:id=0x001,data=deadbeef,rate=200,at={HARMLESS_AT_S},for=1")  # a stray ID
DELAY_NS = 20_000_000


@pytest.fixture(scope="module")
def harmless(channel: str, tmp_path_factory: pytest.TempPathFactory) -> FaultRun:
    return _simulate(channel, tmp_path_factory.mktemp("harmless"), *HARMLESS, duration_s=2.0)


def test_faults_that_cannot_stop_the_rig_leave_it_holding(harmless: FaultRun) -> None:
    run = harmless
    counted = _faults_are_logged(run, {"drop", "delay", "corrupt", "duplicate", "babble"})
    s = run.summary
    # no fault stopped it: a safe stop here is the supervision's answer to a stall of the
    # guest (the log shows the loop waking late while the message was missing), or the
    # controller's answer to such a stop of the drive (its EMCY, its state)
    stops = sorted((stop for stops in s["safety"]["safe_stops"].values() for stop in stops),
                   key=lambda stop: stop["t_ns"])
    stalled = [stop["t_ns"] for stop in stops if stop["cause"] in _TIMEOUTS
               and _stalled_during(run, stop)]
    for stop in stops:
        follows = stop["cause"].startswith(_AFTER_A_STOP) and any(t <= stop["t_ns"]
                                                                  for t in stalled)
        assert stop["t_ns"] in stalled or follows, (stop, stops, _stalls(run))
    if not stops:  # and then the pendulum held
        assert max(s["max_theta1_deg"], s["max_theta2_deg"]) < 30.0, s
    frames = run.frames
    begin = run.fault_time_0 + round(HARMLESS_AT_S * 1e9)
    end = begin + 1_000_000_000

    def sent(cob: int, sender: str) -> list[TimedFrame]:
        return [tf for tf in frames if tf.frame.can_id == cob and tf.sender == sender
                and begin <= tf.tx_ns < end]

    # drop: the heartbeats that came and those dropped are one every 100 ms
    heartbeats = len(sent(0x702, "encoder_lower")) + counted["drop"]
    assert abs(heartbeats - 1e9 / RIG.heartbeat_period_ns) <= 1
    assert 0 < counted["drop"] < heartbeats
    # delay: the drive's heartbeats from the first delayed one on are the delayed ones, in
    # order: each on the bus 20 ms or more after the drive sent it, later again by as much as
    # the loop woke late (median measured 0.6-1.0 ms; a stall delays one, not most)
    sent = sorted(e["clock_ns"] for e in run.events("faults", "delay"))
    came = [tf.rx_ns for tf in frames if tf.frame.can_id == 0x701 and tf.tx_ns >= sent[0]]
    late = [rx - t - DELAY_NS for t, rx in zip(sent, came[:len(sent)], strict=True)]
    assert min(late) >= 0 and statistics.median(late) < 5_000_000, late
    # corrupt: the flipped heartbeats are on the wire; those that name no state are refused
    corrupt = run.events("faults", "corrupt")
    flipped = [bytes.fromhex(e["corrupted"]) for e in corrupt]
    # each was queued (tx_ns: the loop's wake-up that handled it) at or after its event's time
    # and no later than the layer's clock read (clock_ns): a stall of the guest between the
    # heartbeat's due time and that wake-up moves the frame, not the window's ends
    lo, hi = corrupt[0]["t_ns"], corrupt[-1]["clock_ns"]
    assert [tf.frame.data for tf in frames if tf.frame.can_id == 0x703
            and lo <= tf.tx_ns <= hi] == flipped
    refused = [e for e in run.events("nmt_master", "rejected") if e["can_id"] == 0x703]
    assert len(refused) == sum(1 for f in flipped if f[0] not in _NMT_STATES) > 0
    # duplicate: each doubled TPDO1 is on the wire twice in a row
    tpdo1 = [tf.frame.data for tf in frames if tf.frame.can_id == 0x181]
    twice = {a for a, b in pairwise(tpdo1) if a == b}
    doubled = {bytes.fromhex(e["data"]) for e in run.events("faults", "duplicate")}
    assert doubled and doubled <= twice
    # babble: 200 a second for a second, all on the stray ID
    babble = [tf for tf in frames if tf.sender == "faults"]
    assert {(tf.frame.can_id, tf.frame.data) for tf in babble} == {(0x001, b"\xde\xad\xbe\xef")}
    assert counted["babble"] == 200


# --- two processes: each side its share, the injected frames once ----------------------------
# (windows of 0.2 s: two processes on the guest's one CPU have stalled 150 ms; the silence
# well within the drive side's 0.5 s, after which the controller counts as dead)
TWO_SIDES = (f"silence:node=controller,at={AT_S},for=0.2",  # the control side's node
             "duplicate:node=encoder_lower,id=0x182,at=0.5,for=0.2",  # the drive side's
             "babble:id=0x001,data=00ff,rate=100,at=0.5,for=0.4")  # sent by one side


@pytest.fixture(scope="module")
def two_sides(channel: str, tmp_path_factory: pytest.TempPathFactory) -> RealtimeRun:
    cfg = EpisodeConfig(controller=replace(CONTROLLER, reenable=True),  # as _simulate's
                        rig=replace(RIG, faults=TWO_SIDES),
                        params=PlantParams(track_limit=1000.0), duration_s=DURATION_S,
                        fall_angle_deg=1e6)
    out = tmp_path_factory.mktemp("two-sides") / "run.mcap"
    return run_realtime_processes(cfg, BusOptions(channel=channel), out)


def test_two_processes_share_the_faults(two_sides: RealtimeRun) -> None:
    assert two_sides.ok, two_sides.notes
    assert two_sides.merged_log is not None
    run = FaultRun(two_sides.summary, two_sides.merged_log, TWO_SIDES)
    counted = _faults_are_logged(run, {"silence", "duplicate", "babble"})
    events = run.events("faults")
    assert {e["sender"] for e in events if e["kind"] == "silence"} == {"controller"}
    assert {e["sender"] for e in events if e["kind"] == "duplicate"} == {"encoder_lower"}
    assert counted["babble"] == 40  # 100/s for 0.4 s: from one side, not both
    start = run.began("silence")
    limit = CONSUMER_NS + 2 * PERIOD_NS
    stop, since = _drive_answer_to_silence(run, start, limit)
    assert stop["cause"] in ("SYNC lost", "RPDO1 lost"), stop
    assert stop["t_ns"] - since <= limit, (stop, since, _stalls(run))
    rx = next(rx for rx, cob, _ in _emcys(run.frames, stop["t_ns"]) if cob == 0x081)
    assert rx - since <= limit + WIRE_MARGIN_NS, (rx - since) / 1e6
    # and the torque stays off while the controller is silent (0.2 s)
    forces = {m["force_n"] for t, m in read_topic(run.log, "/plant/state")
              if start + limit <= t <= start + 200_000_000}
    assert forces == {0.0}, forces
    assert run.summary["safety"]["forged_commands"] == 0


def _drive_answer_to_silence(run: FaultRun, start: int, limit: int
                             ) -> tuple[dict[str, Any], int]:
    """The drive's safe stop that answers the controller's silence from ``start`` (run ns),
    and when the silence it answered began.

    As a rule its first stop after ``start``, answering from ``start``. A stall of the control
    side just before the silence is a silence too, and the drive's watches answer it: stopped
    then, with the torque off when the fault begins and no RPDO1 to re-arm its watches after
    it (the controller is silent from ``start``), the drive has nothing left to answer (seen
    in CI: no stop in the window, the next one 0.95 s later). That stop answered the silence
    since the last frame its watch saw (its ``since_ns``), and is judged by the same bounds."""
    stops = run.summary["safety"]["safe_stops"].get("drive", [])
    after = [s for s in stops if s["t_ns"] >= start]
    if after and after[0]["t_ns"] - start <= limit:
        return after[0], start
    before = [s for s in stops if s["t_ns"] < start]
    first = next((m["force_n"] for t, m in read_topic(run.log, "/plant/state") if t >= start),
                 None)
    assert before and first == 0.0, (f"the drive did not stop within {limit / 1e6:.0f} ms of "
                                     f"the silence, nor before it: {stops}; {_stalls(run)}")
    return before[-1], before[-1]["since_ns"]
