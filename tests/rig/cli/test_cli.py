"""The command line as a user meets it: output, JSON summaries, clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli.main import main, parse_args

DIP_RIG = [sys.executable, "-m", "rig.cli"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*DIP_RIG, *args], capture_output=True, text=True, check=False)


def test_model_json_has_the_linear_model() -> None:
    result = run("model", "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    assert len(data["A"]) == 6 and len(data["B"]) == 6
    assert data["controllable"] is True
    assert max(e[0] for e in data["open_loop_eigenvalues"]) == pytest.approx(10.388, abs=1e-3)


def test_simulate_json_summary_and_log(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    result = run("simulate", "--duration", "2", "--out", str(log), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    for key in ("stabilized", "fell", "fall_time_s", "ise", "max_theta1_deg", "max_theta2_deg",
                "loop_delay", "frames", "real_time_factor", "log_path"):
        assert key in summary
    assert summary["log_path"] == str(log) and log.stat().st_size > 10_000
    assert summary["loop_delay"]["loop"]["median_s"] == pytest.approx(0.00119, abs=1e-6)


def test_simulate_with_a_delay_beyond_the_margin_reports_the_fall() -> None:
    result = run("simulate", "--delay", "0.05", "--no-log")
    assert result.returncode == 0, result.stderr
    assert "FELL at t =" in result.stdout


@pytest.mark.parametrize("args,message", [
    (["simulate", "--zeta", "0.5"], "needs both --zeta and --wn"),
    (["simulate", "--delay", "-1"], "non-negative"),
    (["simulate", "--theta1", "45"], "fall angle"),
    (["model", "--param", "m1=-2"], "m1"),
    (["tune", "--executor", "warp://x"], "unknown executor"),
])
def test_bad_options_give_one_clear_line(args: list[str], message: str,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert err.count("\n") == 1


def test_parsing_is_pure_and_help_is_cheap() -> None:
    args = parse_args(["simulate", "--delay", "0.01", "--zeta", "0.4", "--wn", "1.2"])
    assert (args.delay, args.zeta, args.wn) == (0.01, 0.4, 1.2)
    result = subprocess.run([*DIP_RIG, "--help"], capture_output=True, text=True, check=True)
    assert "simulate" in result.stdout and "tune" in result.stdout
    probe = ("import sys, rig.cli.main; "
             "print(sorted(m for m in ('fmpy', 'numpy', 'can', 'mcap') if m in sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=True).stdout.strip()
    assert loaded == "[]"  # heavy imports wait for the command that needs them
