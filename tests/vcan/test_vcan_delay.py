"""vcan_up's netem delay as a separate socket sees it, measured here independently of its probes."""

from __future__ import annotations

import statistics
import subprocess
import time

import can
import pytest

from rig.bus.vcan import TPDO1_ID, VcanStatus, vcan_down, vcan_up

pytestmark = [pytest.mark.vcan, pytest.mark.realtime]

DELAY_S = 0.010
TOLERANCE_S = 0.001
N_FRAMES = 30


def one_way_latencies(channel: str, can_id: int, n: int = N_FRAMES) -> list[float]:
    """Send ``n`` frames on ``can_id`` from one socket; each one's time from the send call to
    the kernel's receive timestamp on another socket (s)."""
    filters: list[can.typechecking.CanFilter] = [{"can_id": can_id, "can_mask": 0x7FF}]
    out = []
    with (
        can.Bus(interface="socketcan", channel=channel, can_filters=filters) as rx,
        can.Bus(interface="socketcan", channel=channel) as tx,
    ):
        for i in range(n):
            t0 = time.time()  # the clock of the kernel's receive timestamps
            tx.send(can.Message(arbitration_id=can_id, data=bytes([i % 256]), is_extended_id=False))
            msg = rx.recv(timeout=1.0)
            assert msg is not None, f"frame 0x{can_id:X} #{i} never arrived"
            # to the kernel's receive stamp: the bus's delay, not this process's wake-up
            out.append(msg.timestamp - t0)
            assert msg.data[0] == i % 256
    return out


def probe(status: VcanStatus, can_id: int) -> float:
    (found,) = [p for p in status.probes if p.can_id == can_id]
    return found.median_s


def test_command_path_only_is_delayed(vcan_channel: str) -> None:
    status = vcan_up(vcan_channel, command_delay_s=DELAY_S, command_ids=(0x201,))
    assert status.echo
    assert "prio" in status.qdisc and "canid(sff 0x201)" in status.qdisc
    assert abs(probe(status, 0x201) - DELAY_S) < TOLERANCE_S
    assert probe(status, TPDO1_ID) < TOLERANCE_S

    command = statistics.median(one_way_latencies(vcan_channel, 0x201))
    feedback = statistics.median(one_way_latencies(vcan_channel, 0x181))
    sync = statistics.median(one_way_latencies(vcan_channel, 0x080))
    assert abs(command - DELAY_S) < TOLERANCE_S, f"0x201 median {command * 1e3:.3f} ms"
    assert feedback < TOLERANCE_S, f"0x181 median {feedback * 1e3:.3f} ms"
    assert sync < TOLERANCE_S, f"SYNC is not a command ID here: {sync * 1e3:.3f} ms"


def test_both_directions_same_delay(vcan_channel: str) -> None:
    status = vcan_up(vcan_channel, command_delay_s=DELAY_S, feedback_delay_s=DELAY_S)
    assert "netem" in status.qdisc and "prio" not in status.qdisc
    for can_id in (0x201, 0x181, 0x080):
        median = statistics.median(one_way_latencies(vcan_channel, can_id))
        assert abs(median - DELAY_S) < TOLERANCE_S, f"0x{can_id:X} median {median * 1e3:.3f} ms"


def test_feedback_path_only_with_sync_on_command_path(vcan_channel: str) -> None:
    status = vcan_up(
        vcan_channel, feedback_delay_s=0.005, command_ids=(0x201, 0x080), command_probe_id=0x080
    )
    assert probe(status, 0x080) < TOLERANCE_S
    assert abs(probe(status, TPDO1_ID) - 0.005) < TOLERANCE_S
    assert statistics.median(one_way_latencies(vcan_channel, 0x201)) < TOLERANCE_S


def test_jitter_adds_up_to_its_size_as_in_virtual_time(vcan_channel: str) -> None:
    """--jitter J means 0..J of extra latency per frame, as the rig's virtual bus adds it."""
    jitter = 0.004
    vcan_up(vcan_channel, command_delay_s=DELAY_S, jitter_s=jitter, command_ids=(0x201,))
    got = one_way_latencies(vcan_channel, 0x201, n=100)
    assert min(got) > DELAY_S - TOLERANCE_S, f"min {min(got) * 1e3:.3f} ms"
    assert abs(statistics.median(got) - (DELAY_S + jitter / 2)) < TOLERANCE_S, \
        f"median {statistics.median(got) * 1e3:.3f} ms"
    assert max(got) - min(got) > jitter / 2  # it does vary


def test_up_again_replaces_the_delay(vcan_channel: str) -> None:
    vcan_up(vcan_channel, command_delay_s=DELAY_S)
    status = vcan_up(vcan_channel)
    assert "netem" not in status.qdisc
    assert probe(status, 0x201) < TOLERANCE_S


def test_vcan_down_removes_the_link(vcan_channel: str) -> None:
    vcan_up(vcan_channel, command_delay_s=DELAY_S, verify=False)
    assert vcan_down(vcan_channel) is True
    shown = subprocess.run(["ip", "link", "show", "dev", vcan_channel], capture_output=True)
    assert shown.returncode != 0
    assert vcan_down(vcan_channel) is False
