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
    bringup = s.get("bringup")
    if bringup:
        writes = sum(len(d["written"]) for d in bringup["devices"])
        print(f"CANopen bring-up: {len(bringup['devices'])} devices checked and configured "
              f"over SDO ({writes} writes), logged; the loop starts at "
              f"t = {bringup['loop_start_s']:.3f} s of the log")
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
    print_safety(s.get("safety") or {}, bringup["loop_start_s"] if bringup else 0.0)
    if s["log_path"]:
        print(f"Log: {s['log_path']}")


def print_safety(safety: dict[str, Any], loop_start_s: float = 0.0) -> None:
    """What went wrong and how the rig answered (rig.control.supervision.safety_report);
    times from the loop's start (``loop_start_s`` of the log's clock)."""
    if not safety:
        return
    injected = safety.get("faults", {}).get("injected", {})
    if injected:
        print("  faults injected: " + ", ".join(f"{k} {v}" for k, v in injected.items()))
    for node, reasons in safety.get("rejected", {}).items():
        print(f"  frames rejected by {node}: "
              + ", ".join(f"{r} {n}" for r, n in reasons.items()))
    for key, label in (("emcy_sent", "EMCY sent by"), ("emcy_received", "EMCY received by")):
        for node, codes in safety.get(key, {}).items():
            print(f"  {label} {node}: " + ", ".join(f"{c} x{n}" for c, n in codes.items()))
    for node, stops in safety.get("safe_stops", {}).items():
        for stop in stops:
            print(f"  safe stop by {node} at {stop['t_ns'] * 1e-9 - loop_start_s:.3f} s: "
                  f"{stop['cause']} "
                  f"({stop['periods']:.1f} control periods after it began)")
    forged = safety.get("forged_commands", 0)
    print("  commands applied by the drive that the controller did not send: "
          + ("unknown (a side's log does not say)" if forged is None else str(forged)))
