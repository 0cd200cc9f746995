"""``repc-sim`` console script. Bad input -> one clear message on stderr and exit code 2."""

from __future__ import annotations

import argparse
import math
import signal
import sys

from repc_sim.errors import SimUserError, bad_value


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        sys.stderr.write(f"repc-sim: error: {message}\n")
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    from repc_sim.plant import DEFAULT_LOCKSTEP_TIMEOUT_S, DEFAULT_MAVLINK_URL

    p = _Parser(
        prog="repc-sim", description="SITL multirotor plant speaking MAVLink 2 like PX4/ArduPilot"
    )
    p.add_argument("--scenario", required=True, help="bundled scenario name or YAML path")
    p.add_argument("--flavour", default=None, help="px4 | ardupilot (default: the scenario's)")
    p.add_argument(
        "--mavlink",
        default=DEFAULT_MAVLINK_URL,
        help=f"pymavlink URL (default {DEFAULT_MAVLINK_URL})",
    )
    p.add_argument("--lockstep", action="store_true", help="advance time one period per setpoint")
    p.add_argument(
        "--lockstep-timeout",
        default=str(DEFAULT_LOCKSTEP_TIMEOUT_S),
        help="wall seconds to wait for a setpoint before counting it lost",
    )
    p.add_argument("--seed", default="0", help="RNG seed (integer)")
    p.add_argument("--truth-log", default=None, help="MCAP path of the ground-truth log")
    p.add_argument("--duration", default=None, help="simulated seconds (default: the scenario's)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="an autopilot parameter set before the flight, e.g. GUID_OPTIONS=8 "
                        "(repeatable)")
    return p


def _number(field: str, text: str | None, kind=float, positive: bool = False):
    if text is None:
        return None
    try:
        value = kind(text)
    except ValueError:
        raise bad_value(
            field, text, f"expected {'an integer' if kind is int else 'a number'}"
        ) from None
    if kind is float and not math.isfinite(value):
        raise bad_value(field, text, "must be finite")
    if positive and value <= 0:
        raise bad_value(field, text, "must be > 0")
    return value


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        from repc_sim.plant import SimPlant
        from repc_sim.scenario import load_scenario

        seed = _number("--seed", args.seed, int)
        if seed < 0:
            raise bad_value("--seed", args.seed, "must be >= 0")
        duration = _number("--duration", args.duration, float, positive=True)
        timeout = _number("--lockstep-timeout", args.lockstep_timeout, float, positive=True)
        if args.flavour is not None and args.flavour not in ("px4", "ardupilot"):
            raise bad_value("--flavour", args.flavour, "expected px4 or ardupilot")
        scenario = load_scenario(args.scenario)
        params = {}
        for item in args.param:
            name, sep, text = item.partition("=")
            if not sep or not name:
                raise bad_value("--param", item, "expected NAME=VALUE")
            params[name.strip().upper()] = _number(f"--param {name}", text, float)
        plant = SimPlant(
            scenario,
            flavour=args.flavour,
            seed=seed,
            mavlink_url=args.mavlink,
            lockstep=args.lockstep,
            truth_log=args.truth_log,
            lockstep_timeout_s=timeout,
            log=lambda s: print(s, flush=True),
            params=params,
        )
    except SimUserError as err:
        sys.stderr.write(f"repc-sim: error: {err}\n")
        return 2
    signal.signal(signal.SIGTERM, lambda *_: plant.stop())
    signal.signal(signal.SIGINT, lambda *_: plant.stop())
    plant.run(duration)
    return 0
