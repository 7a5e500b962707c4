"""The command line as a user meets it: output, JSON summaries, clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from collections.abc import Callable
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
    # the simulation's option, taken by every side: each refuses a bad one
    (["simulate", "--encoder-noise", "-1"], "encoder noise must be finite and not negative"),
    (["drive", "--encoder-noise", "-1"], "encoder noise must be finite and not negative"),
    (["control", "--encoder-noise", "-1"], "encoder noise must be finite and not negative"),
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


# -- numbers, outputs, failures, exit codes ------------------------------------------------

@pytest.mark.parametrize("option,value", [
    ("--delay", "1e300"), ("--delay", "inf"), ("--feedback-delay", "1e300"),
    ("--period", "1e300"), ("--jitter", "1e300"), ("--duration", "1e300"),
    ("--duration", "inf"), ("--duration", "nan"), ("--duration", "0.001"),
])
def test_out_of_range_numbers_give_one_line_and_no_log(
        option: str, value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.mcap"
    assert main(["simulate", option, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err and "Traceback" not in err, err
    assert not out.exists()


def test_version_and_documented_exit_codes(capsys: pytest.CaptureFixture[str]) -> None:
    from rig.cli import main as cli_main

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.startswith("dip-rig ")
    doc = cli_main.__doc__ or ""
    for code in ("- 0:", "- 1:", "- 2:", "- 3:"):
        assert code in doc
    assert (cli_main.DONE, cli_main.FAILED, cli_main.USAGE, cli_main.RUNTIME_ERROR) == (0, 1, 2, 3)


def test_summary_frames_equal_logged_frames_and_out_needs_force(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rig.logs.info import log_info

    out = tmp_path / "run.mcap"
    assert main(["simulate", "--duration", "1", "--seed", "1", "--json", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    info = log_info(out)
    assert summary["frames"] == info.counts["/can/frames"]
    assert info.state == "finished" and not info.failed
    before = out.read_bytes()
    assert main(["simulate", "--duration", "1", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["simulate", "--duration", "1", "--out", str(out), "--force"]) == 0


def test_a_run_that_raised_is_marked_failed_in_its_log(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from cosim.virtual import episode
    from rig.logs.info import log_info
    from rig.logs.reader import read_metadata

    def broken_watch(*args: object) -> Callable[[int, tuple[float, ...]], str | None]:
        def watch(t_ns: int, state: tuple[float, ...]) -> str | None:
            raise RuntimeError("the plant broke")
        return watch

    # the run's judge, called at every plant step: compiled classes (rig.compiled) take no
    # patched methods, this plain function does
    monkeypatch.setattr(episode, "episode_watch", broken_watch)
    out = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError):
        main(["simulate", "--duration", "1", "--out", str(out)])
    exit_ = read_metadata(out)["summary"]["log.exit"]
    assert exit_ == "error: RuntimeError: the plant broke"
    info = log_info(out)
    assert info.failed and info.state.startswith("run failed")


def test_a_run_of_one_control_period_is_not_held_upright_from_a_tilt(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--duration", "0.005", "--no-log"]) == 0
    assert "held upright" not in capsys.readouterr().out


def test_a_tuning_or_simulation_does_not_import_python_control() -> None:
    """python-control imports matplotlib and scipy.signal (2 s here, longer than a whole pruned
    tuning's episodes on a fast hour): only the commands that use it (LQR, the paper's study)
    may pay for it. A tiny tuning and a short pole-placement run in a fresh interpreter; what
    they imported."""
    code = ("import sys\n"
            "from rig.cli.main import main\n"
            "main(['tune', '--population', '2', '--generations', '1', '--duration', '0.05',"
            " '--executor', 'inline', '--out', sys.argv[1], '--force'])\n"
            "main(['simulate', '--duration', '0.05', '--zeta', '0.7', '--wn', '1.5', '--out',"
            " sys.argv[2], '--force'])\n"
            "print(sorted(m for m in ('control', 'matplotlib', 'scipy.signal')"
            " if m in sys.modules))\n")
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run([sys.executable, "-c", code, f"{tmp}/t.json", f"{tmp}/s.mcap"],
                              capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1] == "[]"
