"""`repc-companion check-config PATH`: validate a settings file and print what it means."""

from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("path", help="YAML settings file")


def run(args) -> int:
    from repc_companion.adaptation.process_noise import levels_m_s2
    from repc_companion.cli import UserError
    from repc_companion.config import ConfigError, load_settings

    try:
        s = load_settings(args.path)
    except ConfigError as exc:
        raise UserError(str(exc)) from None
    if s.link.signing_key:        # read at start: a missing key file stops the daemon there
        from repc_companion.link.signing import SigningKeyError, load_signing_key

        try:
            load_signing_key(s.link.signing_key)
        except SigningKeyError as exc:
            raise UserError(str(exc)) from None
    if s.telemetry.enabled:
        from repc_companion.telemetry.publisher import build_zenoh_config

        try:       # what the daemon inserts into Zenoh's config (json5_overrides included)
            build_zenoh_config(s.telemetry)
        except ValueError as exc:
            raise UserError(f"telemetry: {exc}") from None
    c = s.controller
    print(f"{args.path}: OK")
    print(f"  vehicle {s.vehicle.id}: {s.vehicle_params.name}, {s.vehicle_params.mass_kg} kg, "
          f"hover throttle {s.vehicle_params.hover_throttle:.3f}")
    print(f"  link {s.link.url} (autopilot {s.supervisor.autopilot}, component "
          f"{s.link.source_component})")
    w = levels_m_s2(c.process_noise, c.dt_s)
    print(f"  controller {s.mode}: N={c.horizon}, dt={c.dt_s} s, alpha={c.alpha}, "
          f"{c.tightening} tightening, database capacity {c.capacity}; process noise "
          f"{' / '.join(f'{x:g}' for x in w)} m/s^2 (N / E / D)")
    print(f"  adaptation {s.adaptation.kind}; mission {type(s.mission).__name__} "
          f"{s.mission.duration_s:.1f} s")
    per = s.persistence
    print(f"  telemetry {s.telemetry.mode} {list(s.telemetry.listen_endpoints)}; database "
          f"{s.database_path} (saved {per.save_after_change_s:g} s after an entry is added or "
          f"evicted, every {per.save_period_s:g} s otherwise)")
    lp = s.loop
    start = ("on_arm: nothing is commanded until the pilot arms" if lp.start == "on_arm" else
             "auto: arms and flies as soon as the autopilot and a state are there")
    print(f"  loop {lp.rate_hz:g} Hz, trigger {lp.trigger}; start {start}")
    if lp.solve_latency_cycles:
        print(f"  WARNING loop.solve_latency_cycles {lp.solve_latency_cycles}: the loop waits "
              "for new controllers' solves (lockstep SITL only, never on a vehicle)")
    sup, lg = s.supervisor, s.log
    track = ("off" if sup.tracking_error_max_m == float("inf") else
             f"{sup.tracking_error_max_m:g} m for {sup.tracking_lost_s:g} s")
    print(f"  failsafes: hand-back {sup.handback_mode}; state lost {sup.state_timeout_s:g} s + "
          f"hold {sup.stale_hold_s:g} s; heartbeat {sup.heartbeat_timeout_s:g} s; tracking "
          f"{track}")
    if lg.path:
        print(f"  flight log {lg.path} (earlier ones kept: {lg.keep or 'all'}; written out "
              f"every {lg.flush_period_s:g} s, fsynced every {lg.fsync_period_s:g} s)")
    else:
        print("  flight log: none (log.path null)")
    return 0
