"""`repc-companion fit-issgpr LOG [--out FILE.yaml]`: fit the ISSGPR kernel hyperparameters
(length scale per learner input, signal and noise std) to the training pairs of one flight log
by maximizing the GP log marginal likelihood (``adaptation.fit``).

The pairs are rebuilt from the log's ``state`` and ``control`` channels as the daemon's
``ControlCycle`` feeds the learner: every controller cycle k once airborne (0.3 m above the
height the mission started from) learns the transition from the previous controller cycle,
``observe(x_k, u_{k-1}, x_{k-1})``, through the adaptation built for the flight's settings
(the MCAP metadata ``demo --log`` writes, or ``--config``). Fit on a flight the learner did not
shape (``--set adaptation.kind=none``) to see the field as it is.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

#: Height above the mission's starting point from which the daemon learns (``ControlCycle``).
AIRBORNE_M = 0.3
#: The supervisor modes in which the daemon learns (``service.cycle._LEARNING_STATES``): in
#: the others (landing, hold) the autopilot flies and the logged command is not what flew.
LEARNING_MODES = frozenset({"takeoff", "mission"})


def add_arguments(p) -> None:
    p.add_argument("log", help="MCAP flight log (repc-companion demo --log PATH)")
    p.add_argument("--out", default=None, metavar="FILE.yaml",
                   help="write the fitted values as a settings overlay (adaptation.issgpr)")
    p.add_argument("--config", default=None,
                   help="daemon settings YAML of the flight, when the log does not carry them")
    p.add_argument("--points", type=int, default=1000,
                   help="size of the random subsample the exact GP is fitted on (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the subsample (default 0)")


def _thrust_acc(a_filt: np.ndarray, q) -> np.ndarray:
    """The lag model's thrust-acceleration states as ``ControlCycle._thrust_acc`` forms them:
    the magnitude of the lag-filtered command along the measured body -z axis."""
    if q is None or not np.all(np.isfinite(q)):
        return a_filt.copy()
    w, x, y, z = (float(v) for v in q)
    mag = -float(np.linalg.norm(a_filt))
    return np.array([mag * 2 * (x * z + w * y), mag * 2 * (y * z - w * x),
                     mag * (1 - 2 * (x * x + y * y))])


def transitions(states: list[dict], controls: list[dict], n: int, dt_s: float,
                lag_s: float | None = None):
    """(x_k, u_{k-1}, x_{k-1}) of consecutive controller cycles once airborne, in the modes
    the daemon learns in (``LEARNING_MODES``), as ``ControlCycle.run`` hands them to
    ``Adaptation.observe``.

    ``n`` is the model's state dimension: 6 (position, velocity: logged) or 9 with the
    attitude-lag model (``lag_s``), whose thrust-acceleration states are rebuilt like the
    daemon's: the applied commands low-pass filtered with time constant ``lag_s``
    (``ControlCycle._apply_filter``, from hover thrust; a cycle with a state but no control
    message counts as a hover command once the controller has started) along the logged
    attitude. The filter's unknown start decays in a few ``lag_s``, before the vehicle is
    airborne.
    """
    from repc_companion.vehicle.constants import GRAVITY_M_S2

    if n not in (6, 9) or (n == 9 and lag_s is None):
        raise ValueError(f"the flight's model has {n} states; only position, velocity (6) and "
                         f"the lag model's thrust acceleration (9) can be rebuilt from the log")
    hover = np.array([0.0, 0.0, -GRAVITY_M_S2])
    k_lag = 0.0 if lag_s is None else 1.0 - float(np.exp(-dt_s / lag_s))
    ctrl_by_t = {c.get("t_s"): c for c in controls if c.get("u_ned_m_s2") is not None}
    a_filt = hover.copy()
    out = []
    ground_z = None
    prev = None
    started = False
    for m in sorted(states, key=lambda m: m.get("t_s") or 0.0):
        if m.get("pos_ned_m") is None or m.get("vel_ned_m_s") is None:
            continue
        x = list(m["pos_ned_m"]) + list(m["vel_ned_m_s"])
        if n == 9:
            q = m.get("q_wxyz")
            x += _thrust_acc(a_filt, None if q is None else np.array(q, float)).tolist()
        x = np.array(x, dtype=float)
        c = ctrl_by_t.get(m.get("t_s"))
        if c is None:
            if started:
                a_filt = a_filt + k_lag * (hover - a_filt)
            continue
        started = True
        u = np.array(c["u_ned_m_s2"], dtype=float)
        if ground_z is None:
            ground_z = float(x[2])
        learning = c.get("mode", "mission") in LEARNING_MODES
        if prev is not None and learning and x[2] < ground_z - AIRBORNE_M:
            out.append((x, prev[1], prev[0]))
        prev = (x, u) if learning else None
        a_filt = a_filt + k_lag * (u - a_filt)
    return out


def flight_settings(fl, config: str | None):
    """The settings a loaded flight log was flown with: ``config`` (a path) when given, else
    the log's own metadata. Raises UserError naming what is missing."""
    from repc_companion.cli import UserError
    from repc_companion.config import ConfigError, build_settings, load_settings

    try:
        if config is not None:
            return load_settings(config)
        if fl.config is not None:
            return build_settings(fl.config)
    except ConfigError as exc:
        raise UserError(f"flight settings: {exc}") from None
    raise UserError(f"{fl.path}: the log carries no flight settings (a daemon's own log?); "
                    f"pass the daemon's settings file with --config")


def transitions_of(fl, settings):
    """The airborne controller cycles (``transitions``) of a loaded flight log."""
    from repc_companion.cli import UserError

    if not fl.state or not fl.control:
        raise UserError(f"{fl.path}: needs both the state and the control channel "
                        f"({len(fl.state)} state, {len(fl.control)} control messages)")
    try:
        return transitions(fl.state, fl.control, settings.model.n, settings.controller.dt_s,
                           getattr(settings.model, "lag_s", None))
    except ValueError as exc:
        raise UserError(f"{fl.path}: {exc}") from None


def flight_transitions(log: str, config: str | None):
    """(settings, transitions) of a flight log (:func:`flight_settings`,
    :func:`transitions_of`). Raises UserError naming the file and what is missing."""
    from repc_companion.cli import UserError
    from repc_companion.report.flightlog import LogError, load_flight

    try:
        fl = load_flight(log)
    except LogError as exc:
        raise UserError(str(exc)) from None
    settings = flight_settings(fl, config)
    return settings, transitions_of(fl, settings)


def _pairs(log: str, config: str | None):
    from repc_companion.adaptation.fit import training_pairs
    from repc_companion.cli import UserError

    settings, trans = flight_transitions(log, config)
    z, y, counts = training_pairs(settings.adaptation, settings.model,
                                  settings.controller.dt_s, trans)
    if len(z) < 10:
        raise UserError(f"{log}: only {len(z)} training pairs (airborne controller cycles); "
                        f"need at least 10")
    return settings, z, y, counts


def run(args) -> int:
    import yaml

    from repc_companion.adaptation.fit import (
        fit_hyperparameters,
        gp_log_marginal_likelihood,
        ssgp_log_marginal_likelihood,
        subsample,
    )
    from repc_companion.cli import UserError

    if args.points < 10:
        raise UserError(f"--points {args.points}: need at least 10")
    settings, z, y, counts = _pairs(args.log, args.config)
    current = settings.adaptation.issgpr
    if len(current.length_scales) != z.shape[1]:
        raise UserError(f"the flight's issgpr.length_scales has {len(current.length_scales)} "
                        f"entries, the learner input {z.shape[1]}")
    print(f"{args.log}: {len(z)} training pairs (sample statuses: {counts}), "
          f"{z.shape[1]} inputs, {y.shape[1]} outputs")
    res = fit_hyperparameters(z, y, current, n_points=args.points, seed=args.seed)
    fitted = res.settings(current)
    idx = subsample(len(z), args.points, args.seed)
    names = [f"x[{i}]" for i in range(settings.model.n)] + \
        [f"u[{i}]" for i in range(z.shape[1] - settings.model.n)]
    if settings.model.n == 6:
        names[:6] = ["p_n", "p_e", "p_d", "v_n", "v_e", "v_d"]
    print(f"{'':10s} {'current':>10s} {'fitted':>10s}")
    for name, a, b in zip(names, current.length_scales, fitted.length_scales):
        print(f"{'l ' + name:10s} {a:10.4g} {b:10.4g}")
    print(f"{'signal_std':10s} {current.signal_std:10.4g} {fitted.signal_std:10.4g}")
    print(f"{'noise_std':10s} {current.noise_std:10.4g} {fitted.noise_std:10.4g}")
    rows = [("current", current), ("fitted", fitted)]
    print(f"log marginal likelihood (nats), exact GP on {res.n_points} pairs (seed {args.seed}) "
          f"and the learner's {current.n_frequencies}-frequency features on all {len(z)}:")
    for label, s in rows:
        exact = gp_log_marginal_likelihood(z[idx], y[idx], s.length_scales, s.signal_std,
                                           s.noise_std)
        learner = ssgp_log_marginal_likelihood(s, z, y)
        print(f"  {label:8s} exact {exact:12.1f}   learner {learner:12.1f}")
    print(f"optimizer: {res.iterations} iterations, "
          f"{'converged' if res.converged else 'NOT converged'} ({res.message})")
    ls = list(fitted.length_scales)
    if settings.model.n == 9:      # settings give (p, v, u); the lag states are added as inf
        ls = ls[:6] + ls[9:]
    overlay = {"adaptation": {"issgpr": {
        "length_scales": [round(v, 4) for v in ls],
        "signal_std": round(fitted.signal_std, 6), "noise_std": round(fitted.noise_std, 6)}}}
    if args.out:
        out = Path(args.out)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(f"# repc-companion fit-issgpr {args.log} --points {args.points} "
                           f"--seed {args.seed}\n" + yaml.safe_dump(overlay, sort_keys=False))
        except OSError as exc:
            raise UserError(f"--out {out}: cannot write ({exc.strerror})") from None
        print(f"wrote {out}")
    else:
        sys.stdout.write(yaml.safe_dump(overlay, sort_keys=False))
    return 0
