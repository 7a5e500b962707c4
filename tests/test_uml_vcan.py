"""Run tests/vcan on real SocketCAN: directly where the kernel has CAN, else inside UML.

It must not pass vacuously: the inner run has to pass at least one test and skip none.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
from uml_harness import REPO, UmlUnavailableError, run_in_uml

from rig.bus.vcan import kernel_has_can, vcan_up
from rig.errors import BusError, ConfigError

TIMEOUT_S = float(os.environ.get("DIP_RIG_UML_TIMEOUT_S", "600"))
_SUMMARY = re.compile(r"^=+ (.+) in [\d.]+s", re.MULTILINE)
_COUNT = re.compile(r"(\d+) (passed|failed|skipped|errors?|deselected|xfailed|xpassed)")


def inner_pytest() -> tuple[int, str]:
    argv = [sys.executable, "-m", "pytest", "tests/vcan", "-m", "vcan", "-p", "no:cacheprovider"]
    if kernel_has_can() and os.geteuid() == 0:  # directly (vcan needs root); else in UML
        done = subprocess.run(
            argv, cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT_S, check=False
        )
        return done.returncode, done.stdout + done.stderr
    try:
        return run_in_uml(argv, TIMEOUT_S)
    except UmlUnavailableError as exc:
        pytest.fail(str(exc))


def outcome_counts(output: str) -> dict[str, int]:
    """The counts on pytest's last summary line, e.g. {"passed": 5}."""
    lines = _SUMMARY.findall(output)
    if not lines:
        return {}
    counts = {}
    for n, kind in _COUNT.findall(lines[-1]):
        counts["error" if kind == "errors" else kind] = int(n)
    return counts


@pytest.mark.slow
@pytest.mark.realtime
def test_vcan_suite_passes_on_real_socketcan() -> None:
    rc, output = inner_pytest()
    counts = outcome_counts(output)
    report = f"inner pytest exit status {rc}, counts {counts}; its output:\n{output}"
    assert rc == 0, report
    assert counts.get("passed", 0) > 0, report
    assert counts.get("skipped", 0) == 0, report
    assert counts.get("deselected", 0) == 0, report
    assert counts.get("xfailed", 0) == counts.get("xpassed", 0) == 0, report


def test_outcome_counts_reads_the_summary_line() -> None:
    out = "x\n===== 3 passed, 1 skipped, 2 deselected in 4.51s =====\n"
    assert outcome_counts(out) == {"passed": 3, "skipped": 1, "deselected": 2}
    assert outcome_counts("==== 1 failed, 2 errors in 0.1s ====") == {"failed": 1, "error": 2}
    assert outcome_counts("no summary") == {}


def test_vcan_up_says_what_to_do_without_can() -> None:
    if kernel_has_can():
        pytest.skip("this kernel has CAN")
    with pytest.raises(BusError, match="no CAN support; run the tests through tests/uml"):
        vcan_up("vcan0", command_delay_s=0.01)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"command_delay_s": -0.001},
        {"feedback_delay_s": float("nan")},
        {"command_ids": ()},
        {"command_ids": (0x2000_0000,)},
        {"jitter_s": 0.001},
        {"command_probe_id": 0x181},
        {"feedback_probe_id": 0x201},
        {"probe_count": 0},
    ],
)
def test_vcan_up_rejects_bad_arguments_before_touching_the_system(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        vcan_up("vcan0", **kwargs)


def test_vcan_up_rejects_bad_channel_names() -> None:
    with pytest.raises(ConfigError):
        vcan_up("vcan0; reboot")
