"""The human-readable summary of one episode (virtual or real time)."""

from __future__ import annotations

from typing import Any


def print_summary(s: dict[str, Any], cfg: Any) -> None:
    outcome = ("held upright" if s["stabilized"] else
               f"FELL at t = {s['fall_time_s']:.3f} s ({s['stop_reason']})" if s["fell"]
               else "did not settle (still moving at the end)")
    print(f"Controller: {cfg.controller.description}; command delay "
          f"{cfg.rig.command_delay_ns / 1e6:g} ms, feedback delay "
          f"{cfg.rig.feedback_delay_ns / 1e6:g} ms")
    print(f"Result: {outcome} over {s['sim_time_s']:.2f} s")
    print(f"  ISE {s['ise']:.5g}   max |theta1| {s['max_theta1_deg']:.2f} deg   "
          f"max |theta2| {s['max_theta2_deg']:.2f} deg   max |x| {s['max_cart_m']:.3f} m")
    if s["loop_delay"]:
        ld = s["loop_delay"]
        print(f"  measured loop delay (SYNC -> command at drive) median "
              f"{ld['loop']['median_s'] * 1e3:.3f} ms, command frame "
              f"{ld['command']['median_s'] * 1e3:.3f} ms, feedback frames "
              f"{ld['feedback']['median_s'] * 1e3:.3f} ms")
    print(f"  {s['frames']} frames, bus load {s['bus_load'] * 100:.1f} %, "
          f"real-time factor {s['real_time_factor']:.1f}x")
    if s["log_path"]:
        print(f"Log: {s['log_path']}")
