"""The real-time rig without kernel CAN: python-can's virtual interface and the software delay
stage, the runner's stop rules, pacing, clocks, the launcher's command lines, the log merge.

The real SocketCAN path (two processes, netem) is tests/vcan/test_realtime_vcan.py, run in
User-Mode Linux. Nothing here asserts on wall-clock durations.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from itertools import pairwise
from pathlib import Path
from typing import Any

import can
import pytest
from can.interfaces.virtual import VirtualBus
from rig_run import CONTROLLER, THETA1_AGREEMENT_DEG, real_vs_virtual_theta1

from cosim.plant.resim import resimulate_plant
from cosim.realtime.episode import run_realtime_episode
from cosim.sim_config import SimConfig
from cosim.virtual.episode import EpisodeConfig
from rig.bus.config import BusOptions, open_bus
from rig.bus.delay_stage import DelayStage
from rig.bus.frames import Frame
from rig.bus.node import Node
from rig.bus.vcan import kernel_has_can
from rig.cli.launcher import (
    control_argv,
    drive_argv,
    rig_argv,
    run_realtime_processes,
    sim_argv,
)
from rig.cli.main import main, parse_args
from rig.cli.simulate import rig_config, sim_config
from rig.control.controller import ControllerNode
from rig.errors import BusError, ConfigError
from rig.logs.events import EventLog
from rig.logs.foxglove import PlantView
from rig.logs.merge import merge_logs
from rig.logs.reader import frame_latencies_ns, read_frames, read_metadata, read_topic
from rig.logs.writer import RunLogWriter
from rig.plant_params import PlantParams
from rig.realtime.clock import RunClock
from rig.realtime.pacing import Pacing
from rig.realtime.runner import RealTimeRunner, RunnerResult, stop_on_signals
from rig.replay.check import check_controller, check_node, resimulate_node, scaled_gains
from rig.rig_config import ControllerConfig, RigConfig

DELAY_S = 0.010
MS = 1_000_000


def _episode(duration_s: float = 4.0) -> EpisodeConfig:
    return EpisodeConfig(controller=CONTROLLER, rig=RigConfig().with_delay(command_s=DELAY_S),
                         duration_s=duration_s)


def _virtual(delay_stage: bool = True) -> BusOptions:
    return BusOptions(interface="virtual", channel=f"rt-{os.getpid()}-{time.monotonic_ns()}",
                      delay_stage=delay_stage)


@pytest.fixture(scope="module")
def virtual_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, RunnerResult, Path]:
    log = tmp_path_factory.mktemp("rt") / "rt.mcap"
    result, runner = run_realtime_episode(_episode(), _virtual(), log_path=log)
    return result, runner, log


# --- a real-time episode in one process, on the virtual bus -------------------------------
@pytest.mark.realtime
def test_a_short_real_time_run_holds_the_pendulum(virtual_run: tuple[Any, RunnerResult, Path]
                                                  ) -> None:
    result, runner, _ = virtual_run
    assert result.stabilized and not result.fell, result
    assert result.sim_time_s >= 4.0
    assert result.controller["commands"] > 700
    assert runner.stop_reason == "the controller stopped the network (NMT stop)" or \
        runner.stop_reason == "ran its duration"
    assert runner.unconfirmed == 0 and runner.logged == runner.sent


@pytest.mark.realtime
def test_the_delay_stage_makes_the_configured_delay(virtual_run: tuple[Any, RunnerResult, Path]
                                                    ) -> None:
    _, _, log = virtual_run
    command = frame_latencies_ns(log, 0x201)
    assert min(command) >= DELAY_S * 1e9  # never released early
    assert abs(statistics.median(command) * 1e-9 - DELAY_S) < 1e-3
    assert statistics.median(frame_latencies_ns(log, 0x181)) < 1 * MS  # not a delayed ID
    config = read_metadata(log)["config"]
    assert config["delay_made_by"] == "software delay stage" and config["side"] == "both"


@pytest.mark.realtime
def test_pacing_is_in_the_result_and_the_log(virtual_run: tuple[Any, RunnerResult, Path]
                                            ) -> None:
    _, runner, log = virtual_run
    pacing = runner.pacing
    assert pacing["cycles"] > 700 and pacing["control_period_s"] == 0.005
    for key in ("period_jitter", "lateness", "rx_handling"):
        stats = pacing[key]
        assert isinstance(stats, dict) and stats["count"] > 0
        assert 0 <= stats["median_s"] <= stats["p99_s"] <= stats["max_s"]
    assert isinstance(pacing["overruns"], int) and 0 < pacing["load"] < 1  # type: ignore[operator]
    summary = read_metadata(log)["summary"]
    assert '"period_jitter"' in summary["realtime"] and summary["real_time_factor"]


@pytest.mark.realtime
def test_real_time_agrees_with_virtual_time(virtual_run: tuple[Any, RunnerResult, Path],
                                            tmp_path: Path) -> None:
    _, _, log = virtual_run
    _, common, worst = real_vs_virtual_theta1(log, _episode(), tmp_path / "virtual.mcap")
    assert common >= 3990
    assert worst < THETA1_AGREEMENT_DEG, f"max |dtheta1| {worst:.4f} deg"


@pytest.mark.realtime
def test_the_log_names_the_bus_the_frames_were_on(virtual_run: tuple[Any, RunnerResult, Path]
                                                  ) -> None:
    _, _, log = virtual_run
    channel = read_metadata(log)["config"]["bus.channel"]
    with can.LogReader(log) as reader:
        assert {msg.channel for msg in reader} == {channel}


@pytest.mark.realtime
def test_the_real_time_log_re_simulates_bit_for_bit(virtual_run: tuple[Any, RunnerResult, Path]
                                                    ) -> None:
    """Nodes handle each frame as of its rx time, the plant steps as in virtual time: the
    recorded commands drive a fresh plant along the recorded trajectory exactly, and the
    rebuilt controller answers the recorded feedback with the recorded commands."""
    _, runner, log = virtual_run
    plant = resimulate_plant(log)
    assert plant.states >= 4000
    assert plant.max_state_deviation == 0.0 and plant.max_force_deviation_n == 0.0, \
        (f"{plant.describe()}; CLOCK_REALTIME offset moved by up to "
         f"{runner.clock_offset_drift_ns} ns, handled late {runner.handled_late}, plant "
         f"ahead {read_metadata(log)['summary']['plant_ahead']}")
    check = check_controller(log)
    assert check.ok, check.describe()
    assert check.by_id[0x201] > 700 and check.tx_lag_ns is not None
    assert 0 <= check.tx_lag_ns[0] <= check.tx_lag_ns[1]  # sent after the event, never before
    changed = check_controller(log, lambda c: scaled_gains(c, 1.01))
    assert changed.first_difference is not None
    assert changed.first_difference.expected is not None
    assert changed.first_difference.expected.frame.can_id == 0x201


class _StaleSyncBus(VirtualBus):
    """python-can's virtual bus whose every ``every``-th SYNC comes stamped ``stale_s`` earlier
    than it was sent: as if this process had got it that much after the bus stamped it (a
    stall between the two, or CLOCK_REALTIME stepped back). Only one sent more than
    ``stale_s`` + 0.3 ms after the SYNC before it, so that the stamps keep their order."""

    def __init__(self, channel: str, every: int, stale_s: float) -> None:
        super().__init__(channel=channel, receive_own_messages=True)
        self._every, self._stale_s, self._syncs = every, stale_s, 0
        self._last_sync_s: float | None = None
        self.staled = 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None and msg.arbitration_id == 0x080:
            self._syncs += 1
            last, self._last_sync_s = self._last_sync_s, msg.timestamp
            if (self._syncs % self._every == 0 and last is not None
                    and msg.timestamp - last > self._stale_s + 3e-4):
                msg.timestamp -= self._stale_s
                self.staled += 1
        return msg, filtered


@pytest.mark.realtime
def test_a_frame_that_finds_the_plant_past_it_still_re_simulates_bit_for_bit(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A SYNC stamped 4 ms before this process got it finds the plant, stepped towards the
    wall clock meanwhile (SETTLE_NS behind it, 2 ms), past its rx time: the drive and the
    encoders act where the plant is. Each such SYNC is counted and a plant_ahead event, and
    the re-simulation delivers it there (delivered at its rx time, measured: the re-simulated
    plant stops at an instant the real one never did, and parts from the log by 1e-10)."""
    import cosim.realtime.episode as episode_module

    options = _virtual()
    bus = _StaleSyncBus(options.channel, every=20, stale_s=0.004)
    monkeypatch.setattr(episode_module, "open_bus", lambda _: bus)
    log = tmp_path / "stale.mcap"
    result, _ = run_realtime_episode(_episode(2.0), options, log_path=log)
    assert not result.fell and bus.staled >= 10
    ahead = [m for _, m in read_topic(log, "/events") if m["kind"] == "plant_ahead"]
    counted = json.loads(read_metadata(log)["summary"]["plant_ahead"])
    # ahead unless the wake-up that sent it did not follow the clock (a frame came first)
    assert bus.staled >= len(ahead) == counted >= bus.staled // 2, (len(ahead), bus.staled)
    # about 4 - 2 ms (the plant follows the wall clock SETTLE_NS behind), and never as far
    # as the SYNC's true send time: the plant never passes the wall clock
    assert all(0 < m["ahead_ns"] < 4 * MS for m in ahead), [m["ahead_ns"] for m in ahead]
    plant = resimulate_plant(log)
    assert plant.states >= 2000
    assert plant.max_state_deviation == 0.0 and plant.max_force_deviation_n == 0.0, \
        plant.describe()


@pytest.mark.realtime
def test_a_safe_stop_of_the_drives_watchdog_re_simulates_bit_for_bit(tmp_path: Path) -> None:
    """The controller's frames lost for 50 ms: the drive's watchdog, on the timer grid its
    runner started it on (before the plant's t = 0, the log's plant_start says when), takes
    the torque off. The re-simulated drive runs on that grid too, so its safe stop comes at the
    same instant (started at the plant's t = 0 it came up to a period off: measured, the
    trajectories then part by 0.08 rad/s and the forces by 1.1 N)."""
    rig = replace(RigConfig().with_delay(command_s=DELAY_S),
                  faults=("silence:node=controller,at=1,for=0.05",))
    log = tmp_path / "silenced.mcap"
    run_realtime_episode(EpisodeConfig(controller=CONTROLLER, rig=rig, duration_s=2.0),
                         _virtual(), log_path=log)
    stops = [m for _, m in read_topic(log, "/events")
             if m["source"] == "drive" and m["kind"] == "safe stop"]
    assert len(stops) == 1 and stops[0]["cause"].endswith("lost"), stops
    start = read_metadata(log)["plant_start"]
    assert int(start["nodes_started_ns"]) < int(start["origin_ns"])
    plant = resimulate_plant(log)
    assert plant.states >= 1000
    assert plant.max_state_deviation == 0.0 and plant.max_force_deviation_n == 0.0, \
        plant.describe()


# --- the runner's rules, with small nodes -------------------------------------------------
class _Talker(Node):
    """Sends one frame when started; remembers what it hears."""

    def __init__(self, name: str, can_id: int, accepts: set[int]) -> None:
        super().__init__()
        self.name, self._id, self.accepts = name, can_id, frozenset(accepts)
        self.heard: list[Frame] = []

    def start(self, now_ns: int) -> None:
        self.port.send(Frame(self._id, b"\x01"))

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        self.heard.append(frame)


def _runner(bus: can.BusABC, nodes: list[Node], **kwargs: Any) -> RealTimeRunner:
    return RealTimeRunner(bus, nodes, rig=RigConfig(), clock=RunClock(), **kwargs)


@pytest.mark.realtime
def test_frames_reach_the_other_local_nodes_and_are_logged_once(tmp_path: Path) -> None:
    a, b = _Talker("a", 0x101, {0x102}), _Talker("b", 0x102, {0x101, 0x102})
    bus = open_bus(_virtual())
    with bus, RunLogWriter(tmp_path / "n.mcap") as log:
        result = _runner(bus, [a, b], log=log).run(_now_plus(0.1))
    assert [f.can_id for f in a.heard] == [0x102]
    assert [f.can_id for f in b.heard] == [0x101]  # not its own frame
    assert result.sent == result.logged == 2 and result.foreign == 0
    frames = list(read_frames(tmp_path / "n.mcap"))
    assert sorted((tf.frame.can_id, tf.sender) for tf in frames) == [(0x101, "a"), (0x102, "b")]
    assert all(tf.rx_ns >= tf.tx_ns for tf in frames)


def _now_plus(seconds: float) -> int:
    return round(seconds * 1e9)  # RunClock() counts from its creation: ~ run start


class _EchoLosingBus(VirtualBus):
    """python-can's virtual bus with one fault: the echo of each frame ``lose`` picks never
    comes back to this bus; the frame still reaches every other bus on the channel."""

    def __init__(self, channel: str, lose: Callable[[can.Message], bool]) -> None:
        super().__init__(channel=channel, receive_own_messages=True)
        self._lose = lose

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._lose(msg):
            super().send(msg, timeout)
            return
        self.receive_own_messages = False
        try:
            super().send(msg, timeout)
        finally:
            self.receive_own_messages = True


class _Counter(Node):
    """Sends frames 0x181 [0], [1], ... [count - 1], one a millisecond, then stops the run;
    ``sent_at``: the run clock read just after each send."""

    name = "counter"

    def __init__(self, count: int) -> None:
        super().__init__()
        self.count, self.sent = count, 0
        self.sent_at: list[int] = []
        self.stop_run: Callable[[str], None] = lambda why: None

    def start(self, now_ns: int) -> None:
        self.port.arm_timer(now_ns + MS, "send")

    def on_timer(self, tag: str, now_ns: int) -> None:
        self.port.send(Frame(0x181, bytes([self.sent])))
        self.sent_at.append(self.port.now_ns())
        self.sent += 1
        if self.sent < self.count:
            self.port.arm_timer(now_ns + MS, tag)
        else:
            self.stop_run("all sent")


def test_a_frame_whose_echo_never_comes_is_logged_and_counted(tmp_path: Path) -> None:
    """Frames 3 and 4 lose their echoes mid-run (frame 5's comes first), frame 9, the last,
    at the end: the three are still in the log, as events with all they were, at their tx
    times, and counted; /can/frames holds the seven the bus echoed. Nothing here depends on
    timing: the virtual bus echoes every other frame at once."""
    channel, lost = f"echo-{os.getpid()}-{time.monotonic_ns()}", {3, 4, 9}
    log_path = tmp_path / "echo.mcap"
    counter = _Counter(10)
    with (_EchoLosingBus(channel, lambda m: m.data[0] in lost) as bus,
          can.Bus(interface="virtual", channel=channel) as peer,
          RunLogWriter(log_path) as log):
        runner = _runner(bus, [counter], log=log)
        counter.stop_run = runner.request_stop
        result = runner.run()
        heard = [bytes(m.data) for m in iter(lambda: peer.recv(0), None)]
    assert heard == [bytes([i]) for i in range(10)]  # the bus lost no frame, only echoes
    assert (result.sent, result.logged, result.unconfirmed) == (10, 7, 3)
    frames = [tf for tf in read_frames(log_path) if tf.sender == "counter"]
    assert [tf.frame.data[0] for tf in frames] == [0, 1, 2, 5, 6, 7, 8]
    events = [m for _, m in read_topic(log_path, "/events") if m["kind"] == "echo lost"]
    assert [(e["can_id"], e["data"], e["sender"], e["is_extended"], e["is_remote"])
            for e in events] == [(0x181, f"{i:02x}", "counter", False, False) for i in (3, 4, 9)]
    assert [e["detail"] for e in events] == 2 * ["the echo of a later frame of its ID came "
                                                 "first"] + ["no echo by the end of the run"]
    # at their tx times, in send order (a late wake-up may send two at one tx time), and
    # not when the loss was found (after the next echo came, or at the end)
    tx = {tf.frame.data[0]: tf.tx_ns for tf in frames}
    at = {int(e["data"], 16): e["t_ns"] for e in events}
    assert tx[2] <= at[3] <= at[4] <= tx[5] and tx[8] <= at[9]
    assert all(at[i] <= counter.sent_at[i] for i in lost)
    lines = [m["message"] for _, m in read_topic(log_path, "/log")]
    assert sum("0x181" in line and "echo never came" in line for line in lines) == 3


class _LateSenderThenStop(Node):
    """Two timers due at one instant: the first sends three frames 2 ms late (a slow handler),
    the second stops the run. The echoes are on the bus when the second fires, received after
    its due time: taken off the bus with it, not handled (the run stopped), but logged."""

    name = "late"

    def __init__(self) -> None:
        super().__init__()
        self.stop_run: Callable[[str], None] = lambda why: None

    def start(self, now_ns: int) -> None:
        self.port.arm_timer(now_ns + MS, "send")
        self.port.arm_timer(now_ns + MS, "stop")

    def on_timer(self, tag: str, now_ns: int) -> None:
        if tag == "stop":
            self.stop_run("stopped")
            return
        time.sleep(0.002)
        for i in range(3):
            self.port.send(Frame(0x182, bytes([i])))


def test_echoes_taken_with_the_timer_that_stops_the_run_are_logged(tmp_path: Path) -> None:
    log_path = tmp_path / "late.mcap"
    node = _LateSenderThenStop()
    with open_bus(_virtual(delay_stage=False)) as bus, RunLogWriter(log_path) as log:
        runner = _runner(bus, [node], log=log)
        node.stop_run = runner.request_stop
        result = runner.run()
    assert (result.sent, result.logged, result.unconfirmed) == (3, 3, 0)
    assert [tf.frame.data for tf in read_frames(log_path)] == [b"\x00", b"\x01", b"\x02"]


@pytest.mark.realtime
def test_a_silent_other_side_stops_the_run_with_a_clear_reason() -> None:
    options = _virtual(delay_stage=False)
    listener = _Talker("me", 0x101, {0x181})
    with open_bus(options) as bus, can.Bus(interface="virtual", channel=options.channel) as peer:
        def talk() -> None:
            for i in range(3):
                peer.send(can.Message(arbitration_id=0x181, data=bytes([i]),
                                      is_extended_id=False))
                time.sleep(0.02)

        thread = threading.Thread(target=talk)
        thread.start()
        result = _runner(bus, [listener], remote="the peer",
                         silence_timeout_ns=200 * MS).run(_now_plus(30))
        thread.join()
    assert result.remote_lost and not result.interrupted
    assert result.stop_reason.startswith("the peer went silent: no frame from it for")
    assert result.foreign == 3 and len(listener.heard) == 3


@pytest.mark.realtime
def test_a_missing_other_side_stops_the_run_after_the_startup_wait() -> None:
    with open_bus(_virtual(delay_stage=False)) as bus:
        result = _runner(bus, [_Talker("me", 0x101, set())], remote="the peer",
                         startup_timeout_ns=100 * MS).run(_now_plus(30))
    assert result.remote_lost
    assert result.stop_reason.startswith("never heard from the peer in")


@pytest.mark.realtime
def test_sigterm_ends_the_run_cleanly() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with open_bus(_virtual(delay_stage=False)) as bus:
        runner = _runner(bus, [_Talker("me", 0x101, set())])
        timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM))
        with stop_on_signals(runner):
            timer.start()
            result = runner.run(_now_plus(30))
    timer.join()
    assert result.interrupted and result.stop_reason == "stopped by SIGTERM"
    assert signal.getsignal(signal.SIGTERM) is before  # restored


# --- pieces -------------------------------------------------------------------------------
def test_delay_stage_holds_delayed_ids_in_order() -> None:
    stage: DelayStage[str] = DelayStage(RigConfig().with_delay(command_s=0.01))
    assert stage.hold(0x181, 5, "feedback") is None  # not delayed: handle it now
    assert stage.hold(0x201, 100, "first") == 100 + 10 * MS
    assert stage.hold(0x201, 200, "second") == 200 + 10 * MS
    assert list(stage.due(100 + 10 * MS - 1)) == []
    assert stage.next_release_ns == 100 + 10 * MS
    assert [item for _, item in stage.due(300 + 10 * MS)] == ["first", "second"]
    assert len(stage) == 0 and stage.next_release_ns is None
    with pytest.raises(ConfigError, match="fixed delays only"):
        DelayStage(RigConfig(latency_jitter_ns=1000))


def test_pacing_reports_jitter_lateness_and_overruns() -> None:
    pacing = Pacing("sync", 5 * MS)
    for due, late in ((0, 100_000), (5 * MS, 300_000), (10 * MS, 100_000), (15 * MS, 6 * MS)):
        pacing.fired("sync", due, due + late)
    pacing.fired("heartbeat", 0, 9 * MS)  # another timer: not the control period
    s = pacing.summary(wall_ns=100 * MS, busy_ns=10 * MS)
    assert s["cycles"] == 4 and s["overruns"] == 1 and s["load"] == pytest.approx(0.1)
    jitter: Any = s["period_jitter"]
    assert jitter["count"] == 3 and jitter["max_s"] == pytest.approx(5.9e-3)
    assert jitter["median_s"] == pytest.approx(0.2e-3)
    lateness: Any = s["lateness"]
    assert lateness["max_s"] == pytest.approx(6e-3) and lateness["min_s"] == pytest.approx(1e-4)


def test_run_clock_puts_python_can_timestamps_on_the_run_clock() -> None:
    clock = RunClock()
    shared = RunClock(clock.epoch_ns)  # a second process given the same epoch
    before = clock.now_ns()
    stamped = clock.from_timestamp(time.time())
    after = shared.now_ns()
    assert before - MS < stamped < after + MS
    clock.refresh()
    assert clock.offset_drift_ns < MS


def test_who_makes_the_delay() -> None:
    delayed, plain = RigConfig().with_delay(command_s=0.01), RigConfig()
    assert BusOptions().delay_made_by(delayed) == "kernel netem"
    assert BusOptions(delay_stage=True).delay_made_by(delayed) == "software delay stage"
    assert BusOptions(interface="virtual").delay_made_by(plain) == "none"
    with pytest.raises(ConfigError, match="cannot delay frames by itself: add --delay-stage"):
        BusOptions(interface="virtual").delay_made_by(delayed)


def test_buses_that_cannot_open_say_why() -> None:
    with pytest.raises(BusError, match="python-can cannot open the no-such-bus interface"):
        open_bus(BusOptions(interface="no-such-bus"))
    if not kernel_has_can():
        with pytest.raises(BusError, match="this kernel has no CAN support"):
            open_bus(BusOptions())


# --- the launcher's command lines and the merge -------------------------------------------
def test_side_command_lines_rebuild_the_configuration() -> None:
    cfg = EpisodeConfig(controller=ControllerConfig(gains=(1.5, -2.0, 3.25, 4.0, -5.0, 6.125),
                                                    max_force_n=80.0, description="mine",
                                                    reenable=True),
                        rig=RigConfig(seed=3, control_period_ns=4 * MS, bitrate=250_000,
                                      feedback_timeout_periods=4, rpdo_timeout_periods=5,
                                      sync_timeout_periods=6).with_delay(0.012, 0.003),
                        sim=SimConfig(encoder_noise_counts=0.5),
                        params=PlantParams(m1=0.4), duration_s=2.5, theta1_deg=2.0,
                        fall_angle_deg=1e6)
    cfg = replace(cfg, rig=replace(cfg.rig, faults=("silence:node=controller,at=1",
                                                    "babble:id=0x1,rate=5")))
    bus = BusOptions(interface="socketcan", channel="vcan7", delay_stage=True)
    drive = parse_args(drive_argv(cfg, bus, log=Path("d.mcap"), clock=(42, -7),
                                  ready_file=Path("r"), startup_timeout_s=9.0))
    control = parse_args(control_argv(cfg, bus, log=Path("c.mcap"), clock=(42, -7),
                                      startup_timeout_s=9.0))
    for args in (drive, control):
        assert rig_config(args) == cfg.rig
        assert (args.epoch_ns, args.clock_offset_ns) == (42, -7)
        assert (args.interface, args.channel, args.delay_stage) == ("socketcan", "vcan7", True)
    assert sim_config(drive) == cfg.sim  # the drive side's; the control side has no use for it
    assert dict(drive.param) == {"m1": 0.4}
    assert (drive.duration, drive.theta1, drive.theta2) == (2.5, 2.0, 3.0)
    assert drive.fall_angle == 1e6
    # both sides get every fault spec (the merge needs one rig), the injected frames come once
    assert (drive.no_fault_injection, control.no_fault_injection) == (False, True)
    assert control.gains == cfg.controller.gains and control.max_force == 80.0
    assert control.description == "mine" and control.reenable
    with pytest.raises(ConfigError, match="cannot pass"):
        rig_argv(RigConfig(apply_at_sync=True))
    with pytest.raises(ConfigError, match="cannot pass"):
        sim_argv(SimConfig(plant_step_ns=MS // 2))


def _side_log(path: Path, side: str, epoch_ns: int, frames: list[tuple[int, int, int]]) -> None:
    with RunLogWriter(path) as log:
        log.metadata("config", {"rig": RigConfig().as_json(), "side": side,
                                "clock.epoch_monotonic_ns": str(epoch_ns)})
        for can_id, tx, rx in frames:
            log.frame(Frame(can_id, b"\x00"), tx, rx, side)
        log.signals(f"/{side}/x", frames[0][2], {"v": 1.0})
        EventLog(log).event(frames[0][2], side, "rejected", {"reason": "test", "can_id": 7})
        log.close({"side": side})


def test_merge_puts_every_frame_once_on_one_clock(tmp_path: Path) -> None:
    _side_log(tmp_path / "d.mcap", "drive", 1000, [(0x181, 10, 20), (0x181, 5010, 5020)])
    _side_log(tmp_path / "c.mcap", "control", 0, [(0x080, 0, 30), (0x201, 1040, 11040)])
    sides = merge_logs([tmp_path / "d.mcap", tmp_path / "c.mcap"], tmp_path / "m.mcap",
                       {"verdict": "ok"})
    assert [(s.side, s.shift_ns, s.frames, s.complete) for s in sides] == \
        [("drive", 1000, 2, True), ("control", 0, 2, True)]
    merged = [(tf.frame.can_id, tf.tx_ns, tf.rx_ns) for tf in read_frames(tmp_path / "m.mcap")]
    assert merged == [(0x080, 0, 30), (0x181, 1010, 1020), (0x181, 6010, 6020),
                      (0x201, 1040, 11040)]
    meta = read_metadata(tmp_path / "m.mcap")
    assert meta["config"]["side"] == "merged" and meta["config"]["sides"] == "drive,control"
    assert meta["drive.summary"]["side"] == "drive" and meta["summary"]["verdict"] == "ok"
    assert [t for t, _ in read_topic(tmp_path / "m.mcap", "/drive/x")] == [1020]
    # every side's events, on the merged clock, each with its /log line
    assert [(t, e["source"], e["kind"], e["can_id"]) for t, e in
            read_topic(tmp_path / "m.mcap", "/events")] == [(30, "control", "rejected", 7),
                                                             (1020, "drive", "rejected", 7)]
    assert [t for t, _ in read_topic(tmp_path / "m.mcap", "/log")] == [30, 1020]


def _viewed_side_log(path: Path, side: str, epoch_ns: int) -> None:
    """A side log with the Foxglove view of one plant state and two events."""
    with RunLogWriter(path) as log:
        log.metadata("config", {"rig": RigConfig().as_json(), "side": side,
                                "clock.epoch_monotonic_ns": str(epoch_ns)})
        log.frame(Frame(0x080, b""), 0, 10, side)
        PlantView(log, PlantParams()).show(20, (0.0, 0.1, 0.2, 0.0, 0.0, 0.0))
        events = EventLog(log)
        events.event(30, side, "lost", {"cause": "SYNC lost"})
        events.event(40, "both", "note", {})
        log.close({"side": side})


def _mcap_messages(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """(log time, JSON body) per topic, read with mcap's own reader."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                out.setdefault(channel.topic, []).append((message.log_time,
                                                          json.loads(message.data)))
    return out


def test_merge_copies_the_other_topics_on_the_merged_clock(tmp_path: Path) -> None:
    _viewed_side_log(tmp_path / "d.mcap", "drive", 1000)
    _viewed_side_log(tmp_path / "c.mcap", "control", 0)
    merge_logs([tmp_path / "d.mcap", tmp_path / "c.mcap"], tmp_path / "m.mcap")
    got = _mcap_messages(tmp_path / "m.mcap")
    assert [(t, e["t_ns"], e["source"]) for t, e in got["/events"]] == [
        (30, 30, "control"), (40, 40, "both"), (1030, 1030, "drive"), (1040, 1040, "both")]
    stamps = [(t, m["timestamp"]["nsec"]) for t, m in got["/log"]]
    assert stamps == [(30, 30), (40, 40), (1030, 1030), (1040, 1040)]
    assert [(t, {x["timestamp"]["nsec"] for x in m["transforms"]})
            for t, m in got["/plant/tf"]] == [(20, {20}), (1020, {1020})]
    assert [(t, {e["timestamp"]["nsec"] for e in m["entities"]})
            for t, m in got["/plant/scene"]] == [(0, {0}), (1000, {1000})]
    assert len(got["/plant/angles"]) == 2


def test_merge_keeps_a_message_both_sides_logged_once(tmp_path: Path) -> None:
    _viewed_side_log(tmp_path / "d.mcap", "drive", 0)
    _viewed_side_log(tmp_path / "c.mcap", "control", 0)
    merge_logs([tmp_path / "d.mcap", tmp_path / "c.mcap"], tmp_path / "m.mcap")
    got = _mcap_messages(tmp_path / "m.mcap")
    assert [(t, e["source"]) for t, e in got["/events"]] == [(30, "drive"), (30, "control"),
                                                             (40, "both")]
    assert len(got["/log"]) == 3 and len(got["/plant/tf"]) == 1  # the same view: once
    assert len(got["/plant/scene"]) == 1


def test_log_merge_on_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    _viewed_side_log(tmp_path / "d.mcap", "drive", 0)
    _viewed_side_log(tmp_path / "c.mcap", "control", 0)
    argv = ["log", "merge", str(tmp_path / "d.mcap"), str(tmp_path / "c.mcap"),
            "--out", str(tmp_path / "m.mcap")]
    assert main(argv) == 0
    assert "2 frames from drive (1), control (1)" in capsys.readouterr().out  # once each
    assert len(_mcap_messages(tmp_path / "m.mcap")["/events"]) == 3
    assert main(argv) == 2 and "--force" in capsys.readouterr().err
    assert main([*argv[:3], "--out", argv[2], "--force"]) == 2
    assert "is one of the logs to merge" in capsys.readouterr().err


def test_a_side_log_is_not_re_simulated(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    """One side's log lacks the other side's frames: say so, rather than report a mismatch."""
    _side_log(tmp_path / "d.mcap", "drive", 0, [(0x181, 10, 20)])
    for mode in ("--check", "--plant"):
        assert main(["replay", mode, str(tmp_path / "d.mcap")]) == 3  # LogFormatError
        assert "is the drive side's own log" in capsys.readouterr().err


def test_the_sides_must_agree_on_the_rig(tmp_path: Path) -> None:
    _side_log(tmp_path / "d.mcap", "drive", 0, [(0x181, 10, 20)])
    with RunLogWriter(tmp_path / "c.mcap") as log:
        log.metadata("config", {"rig": RigConfig(seed=1).as_json(), "side": "control"})
    with pytest.raises(ConfigError, match="different rig configurations"):
        merge_logs([tmp_path / "d.mcap", tmp_path / "c.mcap"], tmp_path / "m.mcap")


# --- the command line -----------------------------------------------------------------------
def test_simulate_realtime_on_virtual_needs_the_delay_stage(capsys: pytest.CaptureFixture[str]
                                                            ) -> None:
    assert main(["simulate", "--realtime", "--interface", "virtual", "--delay", "0.01",
                 "--no-log"]) == 2
    assert "add --delay-stage" in capsys.readouterr().err


def test_two_processes_cannot_share_the_virtual_bus(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="connects one process only"):
        run_realtime_processes(_episode(), _virtual(), tmp_path / "x.mcap")


def test_vcan_up_without_kernel_can_says_what_to_do(capsys: pytest.CaptureFixture[str]) -> None:
    if kernel_has_can():
        pytest.skip("this kernel has CAN")
    assert main(["vcan", "up", "--delay", "0.01"]) == 3  # BusError: a runtime error
    assert "no CAN support; run the tests through tests/uml" in capsys.readouterr().err


class _SlowTicker(Node):
    """A 5 ms periodic timer whose third firing takes 12 ms: two and more periods late."""

    name = "ticker"

    def __init__(self) -> None:
        super().__init__()
        self.fired = 0

    def start(self, now_ns: int) -> None:
        self.port.arm_timer(now_ns + 5 * MS, "sync")

    def on_timer(self, tag: str, now_ns: int) -> None:
        self.fired += 1
        if self.fired == 3:
            time.sleep(0.012)
        self.port.arm_timer(now_ns + 5 * MS, "sync")


@pytest.mark.realtime
def test_an_overrun_is_an_event_in_the_log(tmp_path: Path) -> None:
    log_path = tmp_path / "overrun.mcap"
    bus = _virtual(delay_stage=False)
    with open_bus(bus) as can_bus, RunLogWriter(log_path) as log:
        clock = RunClock()
        runner = RealTimeRunner(can_bus, [_SlowTicker()], rig=RigConfig(), clock=clock,
                                log=log, period_tag="sync")
        result = runner.run(clock.now_ns() + 100 * MS)
    assert result.pacing["overruns"] >= 1  # the firing after the slow one: >= 7 ms late
    events = [m for _, m in read_topic(log_path, "/events") if m["kind"] == "overrun"]
    assert len(events) == result.pacing["overruns"]
    assert all(e["source"] == "runner" and e["late_ms"] >= 5.0 for e in events)
    # the handler's 12 ms: the loop was working when the timer fell due
    assert events[0]["cause"] == "busy" and events[0]["busy_ms"] >= 5.0, events[0]
    assert result.pacing["overrun_causes"] == dict(Counter(e["cause"] for e in events))
    lines = [m["message"] for _, m in read_topic(log_path, "/log")]
    assert any("overrun" in line and "ms late" in line for line in lines)


class _OversleepingBus(can.BusABC):
    """python-can's virtual bus whose third wait that times out returns 12 ms after its
    timeout: a system that runs the process late once."""

    def __init__(self, channel: str) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
        self.timeouts = 0
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self._inner.recv(timeout)
        if msg is None and timeout:
            self.timeouts += 1
            if self.timeouts == 3:
                time.sleep(0.012)
        return msg, False

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


class _Ticker(Node):
    name = "ticker"
    accepts = frozenset()

    def start(self, now_ns: int) -> None:
        self.port.arm_timer(now_ns + 5 * MS, "sync")

    def on_timer(self, tag: str, now_ns: int) -> None:
        self.port.arm_timer(now_ns + 5 * MS, "sync")


@pytest.mark.realtime
def test_an_overrun_after_a_late_wake_up_is_put_on_the_system(tmp_path: Path) -> None:
    log_path = tmp_path / "overrun.mcap"
    with _OversleepingBus(f"late{os.getpid()}") as can_bus, RunLogWriter(log_path) as log:
        clock = RunClock()
        runner = RealTimeRunner(can_bus, [_Ticker()], rig=RigConfig(), clock=clock,
                                log=log, period_tag="sync")
        result = runner.run(clock.now_ns() + 60 * MS)
    events = [m for _, m in read_topic(log_path, "/events") if m["kind"] == "overrun"]
    overslept = [e for e in events if e["waited_ms"] >= 7.0]  # (a busy start may come first)
    assert overslept and overslept[0]["cause"] == "woke late", events
    assert overslept[0]["busy_ms"] < overslept[0]["waited_ms"], overslept[0]
    assert result.pacing["overrun_causes"]["woke late"] >= 1


@pytest.mark.realtime
def test_a_sync_producer_that_woke_late_skips_the_missed_cycles_and_replays(tmp_path: Path
                                                                            ) -> None:
    # the controller alone (no feedback: its watch is not armed), on a bus whose third timed-out
    # wait returns 12 ms late: the SYNC due then goes out late, the two cycles it ran into are
    # skipped, and the next SYNC keeps the 5 ms grid
    log_path = tmp_path / "skip.mcap"
    rig = RigConfig()
    with _OversleepingBus(f"skip{os.getpid()}") as can_bus, RunLogWriter(log_path) as log:
        clock = RunClock()
        controller = ControllerNode(rig, CONTROLLER)
        runner = RealTimeRunner(can_bus, [controller], rig=rig, clock=clock, log=log,
                                period_tag="sync")
        runner.run(clock.now_ns() + 60 * MS)
    events = [m for _, m in read_topic(log_path, "/events") if m["kind"] == "overrun"]
    assert events and controller.syncs_skipped == sum(
        e["late_ns"] // rig.control_period_ns for e in events) >= 2, events
    syncs = [tf.tx_ns for tf in read_frames(log_path) if tf.frame.can_id == 0x080]
    assert len(syncs) == controller.cycles
    # the log replays bit for bit with the runner's lateness, and not without it
    report = check_node(log_path, ControllerNode(rig, CONTROLLER), wall_clock=True)
    assert report.ok, report.describe()
    frames = sorted(read_frames(log_path), key=lambda tf: tf.rx_ns)
    start = min(tf.tx_ns for tf in frames if tf.sender == "controller")
    again = ControllerNode(rig, CONTROLLER)
    port, *_ = resimulate_node(again, frames, log_path, start)
    port.fire_timers(again, syncs[-1])  # (it hears no frame: its timers fire up to the end)
    unskipped = [tf for tf in port.sent if tf.frame.can_id == 0x080 and tf.tx_ns <= syncs[-1]]
    assert len(unskipped) == len(syncs) + controller.syncs_skipped


class _LaggingBus(can.BusABC):
    """python-can's virtual bus handing each received message over ``lag_s`` after its
    timestamp, which it keeps: a kernel whose socket delivery lags its receive stamps (as
    softirqs do in User-Mode Linux), so a frame stamped before a timer's due time can reach
    the runner after that timer fired."""

    def __init__(self, channel: str, lag_s: float) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
        self._lag = lag_s
        self._held: list[can.Message] = []
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = time.time() + (timeout or 0.0)
        while True:
            while (msg := self._inner.recv(0)) is not None:
                self._held.append(msg)
            if self._held and time.time() >= self._held[0].timestamp + self._lag:
                return self._held.pop(0), False
            if time.time() >= deadline:
                return None, False
            time.sleep(0.0002)

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


class _TickCounter(Node):
    """Boots (a frame at its start, as rig nodes do), then every 5 ms sends how many 0x101
    frames it heard: its output depends on the order in which frames and timer were handled."""

    name = "counter"
    accepts = frozenset({0x101})

    def __init__(self) -> None:
        super().__init__()
        self.heard = 0
        self.started = threading.Event()

    def start(self, now_ns: int) -> None:
        self.started.set()
        self.port.send(Frame(0x701, b"\x00"))
        self.port.arm_timer(now_ns + 5 * MS, "tick")

    def on_frame(self, frame: Frame, now_ns: int) -> None:
        self.heard += 1

    def on_timer(self, tag: str, now_ns: int) -> None:
        self.port.send(Frame(0x181, self.heard.to_bytes(2, "little")))
        self.port.arm_timer(now_ns + 5 * MS, "tick")


@pytest.mark.realtime
def test_frames_handled_after_a_later_timer_replay_in_the_order_handled(tmp_path: Path
                                                                        ) -> None:
    log_path = tmp_path / "late.mcap"
    channel = f"late-{os.getpid()}-{time.monotonic_ns()}"
    with (_LaggingBus(channel, lag_s=0.002) as bus,
          can.Bus(interface="virtual", channel=channel) as peer,
          RunLogWriter(log_path) as log):
        clock = RunClock()
        counter = _TickCounter()
        runner = RealTimeRunner(bus, [counter], rig=RigConfig(), clock=clock, log=log)
        stop = threading.Event()

        def talk() -> None:  # a frame a ms: some are stamped within 2 ms before a tick
            counter.started.wait()  # (a replay starts the node with its first frame)
            i = 0
            while not stop.is_set():
                peer.send(can.Message(arbitration_id=0x101, data=[i & 0xFF],
                                      is_extended_id=False))
                i += 1
                time.sleep(0.001)

        thread = threading.Thread(target=talk)
        thread.start()
        try:
            result = runner.run(clock.now_ns() + 300 * MS)
        finally:
            stop.set()
            thread.join()
    events = [m for _, m in read_topic(log_path, "/events") if m["kind"] == "handled_late"]
    assert result.handled_late == len(events) > 0
    assert all(e["nodes"] == ["counter"] and e["timer_after_ns"] > 0 for e in events)
    report = check_node(log_path, _TickCounter(), wall_clock=True)
    assert report.ok, report.describe()
    assert report.recorded > 40  # ~60 ticks in 0.3 s, and the boot frame
    # in time order alone (the late frames before the timers they followed), it differs
    frames = sorted(read_frames(log_path), key=lambda tf: tf.rx_ns)
    start = min(tf.tx_ns for tf in frames if tf.sender == "counter")
    port, recorded, *_ = resimulate_node(_TickCounter(), frames, log_path, start_ns=start)
    ticks = [tf.frame.data for tf in port.sent if tf.frame.can_id == 0x181]
    logged = [tf.frame.data for tf in recorded if tf.frame.can_id == 0x181]
    n = min(len(ticks), len(logged))
    assert ticks[:n] != logged[:n]


@pytest.mark.realtime
def test_faults_reach_the_one_process_real_time_run(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """``simulate --realtime --one-process --fault``: the faults apply, each is an event and a
    count in the summary, and the spoofed commands the drive applied are reported."""
    log = tmp_path / "faults.mcap"
    bus = _virtual(delay_stage=False)
    assert main(["simulate", "--realtime", "--one-process", "--interface", bus.interface,
                 "--channel", bus.channel, "--duration", "1.5", "--fall-angle", "1e6",
                 "--param", "track_limit=1000", "--json", "--out", str(log),
                 "--fault", "spoof:id=0x201,rate=20,at=0.5,for=0.5",
                 "--fault", "duplicate:id=0x181,at=0.5,for=0.05"]) == 0
    summary = json.loads(capsys.readouterr().out)
    events = [m for _, m in read_topic(log, "/events") if m["source"] == "faults"]
    kinds = {k: sum(1 for e in events if e["kind"] == k) for k in ("spoof", "duplicate")}
    assert summary["safety"]["faults"]["injected"] == kinds
    assert kinds["spoof"] == 10  # 20/s for 0.5 s, on the injector's own timer
    # one TPDO1 per SYNC for 50 ms (the SYNC's rx time may sit at either edge): each twice
    assert 9 <= kinds["duplicate"] <= 11
    tpdo1 = [tf.frame.data for tf in read_frames(log) if tf.frame.can_id == 0x181]
    twice = {a for a, b in pairwise(tpdo1) if a == b}
    assert {bytes.fromhex(e["data"]) for e in events if e["kind"] == "duplicate"} <= twice
    spoofed = [tf for tf in read_frames(log) if tf.sender == "faults"]
    assert len(spoofed) == 10 and {tf.frame.can_id for tf in spoofed} == {0x201}
    # the drive was Operational all along: it applied every one, and they are reported
    assert summary["safety"]["forged_commands"] == 10
