"""`repc-companion fit-process-noise LOG [--out FILE.yaml]`: measure on a flight log how far
ahead the controller's corrected model goes wrong, against what its process noise W
(``controller.process_noise_accel_m_s2``) lets the tube expect, and print the level that
makes the two agree at the end of the horizon (``adaptation.process_noise``).

W sets how fast the uncertainty tube grows over the horizon, so how far the constraints are
tightened: too small and the chance constraints promise more than they keep, too large and
the vehicle is held back for nothing. Measure it on the vehicle: fly the mission with the
settings you will use, then run this on the log (the daemon's own ``log.path`` with
``--config``, or ``repc-companion demo --log``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

AXES = ("north", "east", "down")


def add_arguments(p) -> None:
    p.add_argument("log", help="MCAP flight log (the daemon's log.path, or demo --log PATH)")
    p.add_argument("--config", default=None,
                   help="daemon settings YAML of the flight, when the log does not carry them")
    p.add_argument("--out", default=None, metavar="FILE.yaml",
                   help="write the suggested level as a settings overlay")


def _levels_text(levels) -> str:
    v = np.asarray(levels, float)
    return f"{v[0]:g}" if np.all(v == v[0]) else "[" + ", ".join(f"{x:g}" for x in v) + "]"


def measure(log: str, config: str | None):
    """(settings, current levels (3,), ProcessNoiseFit) of a flight log; UserError when the
    log is unusable or too short."""
    from repc_companion.adaptation.fit_command import flight_transitions

    settings, trans = flight_transitions(log, config)
    return (settings, *measure_transitions(settings, trans, log))


def measure_transitions(settings, trans, where: str):
    """(current levels (3,), ProcessNoiseFit) of a flight's transitions under its settings;
    UserError naming ``where`` when no run spans the horizon."""
    from repc_companion.adaptation.factory import make_adaptation
    from repc_companion.adaptation.process_noise import (
        corrected_residuals,
        fit_process_noise,
        hover_a,
        levels_m_s2,
    )
    from repc_companion.cli import UserError
    from repc_companion.control.discretize import Discretizer

    model, c = settings.model, settings.controller
    a = hover_a(model, c.dt_s)
    adapt = make_adaptation(settings.adaptation, model, c.dt_s)
    runs = corrected_residuals(adapt, trans, Discretizer(model, c.dt_s).predict)
    level = levels_m_s2(c.process_noise, c.dt_s)
    fit = fit_process_noise(runs, a, np.asarray(c.process_noise, float), level, c.horizon)
    if fit is None:
        raise UserError(f"{where}: no run of {c.horizon + 1} consecutive airborne controller "
                        f"cycles ({sum(len(r) for r in runs)} cycles in {len(runs)} runs)")
    return level, fit


def report_lines(fit, level) -> list[str]:
    """The measurement as lines of text (the command's output and the flight report's)."""
    lines = [f"velocity error std k steps ahead (m/s): measured / the tube's open loop with "
             f"process_noise_accel_m_s2 = {_levels_text(level)}",
             f"{'k':>4s}  " + "  ".join(f"{ax:>17s}" for ax in AXES)]
    for k, meas, mod in zip(fit.steps, fit.measured_m_s, fit.model_m_s):
        lines.append(f"{k:4d}  " + "  ".join(f"{m:8.4f} / {w:6.4f}" for m, w in zip(meas, mod)))
    per_axis = ", ".join(f"{ax} {v:.3g}" for ax, v in zip(AXES, fit.level_m_s2))
    lines.append(f"level matching stage {fit.steps[-1]}, per axis (m/s^2): {per_axis}")
    short = [ax for ax, need, have in zip(AXES, fit.level_m_s2, level) if need > have]
    lines.append(f"the current {_levels_text(level)} "
                 + (f"does NOT cover {' and '.join(short)}" if short else "covers every axis"))
    return lines


def suggestion(fit) -> list[float]:
    """[h, h, down]: the larger horizontal level for north and east (which horizontal axis
    errs more follows the flight's path, not the vehicle), the measured down level."""
    horizontal = round(float(max(fit.level_m_s2[:2])), 3)
    return [horizontal, horizontal, round(float(fit.level_m_s2[2]), 3)]


def run(args) -> int:
    import yaml

    from repc_companion.cli import UserError

    settings, level, fit = measure(args.log, args.config)
    kind = settings.adaptation.kind
    print(f"{args.log}: {fit.samples} windows of {fit.steps[-1]} steps "
          f"(dt {settings.controller.dt_s:g} s), the model corrected by the flight's "
          f"adaptation ({kind}, replayed)")
    print("\n".join(report_lines(fit, level)))
    print("suggested: the larger horizontal level for north and east (which horizontal axis "
          "errs more follows this flight's path, not the vehicle), the measured down level")
    overlay = {"controller": {"process_noise_accel_m_s2": suggestion(fit)}}
    if args.out:
        out = Path(args.out)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(f"# repc-companion fit-process-noise {args.log}\n"
                           + yaml.safe_dump(overlay, sort_keys=False, default_flow_style=None))
        except OSError as exc:
            raise UserError(f"--out {out}: cannot write ({exc.strerror})") from None
        print(f"wrote {out}")
    else:
        sys.stdout.write(yaml.safe_dump(overlay, sort_keys=False, default_flow_style=None))
    return 0
