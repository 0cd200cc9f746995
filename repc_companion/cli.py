"""`repc-companion` entry point. Subcommands import their modules lazily so that a user error
in one never costs the start-up time of the others."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# subcommand -> (module, help). Each module exposes `add_arguments(parser)` and `run(args) -> int`.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("repc_companion.service.run_command", "run the companion daemon"),
    "demo": ("repc_companion.demo.run", "fly a bundled SITL scenario (plant + daemon)"),
    "check-config": ("repc_companion.service.check_config_command", "validate a settings file"),
    "preflight": ("repc_companion.service.preflight_command",
                  "check the vehicle and this machine are ready for the daemon (commands "
                  "nothing)"),
    "bench": ("repc_companion.bench.core", "time the Robust EPC decision against daqp and OSQP"),
    "evaluate": ("repc_companion.evaluate.command", "fly the paper's comparisons (R1-R6) in SITL"),
    "bench-adaptation": (
        "repc_companion.bench.adaptation",
        "time the model learners (update + predict per step)",
    ),
    "bench-link": (
        "repc_companion.bench.link",
        "time the MAVLink read (datagram -> state sample) and setpoint send paths",
    ),
    "bench-db": (
        "repc_companion.bench.database",
        "time what a change of the experience table costs the control loop (telemetry, save)",
    ),
    "fit-issgpr": (
        "repc_companion.adaptation.fit_command",
        "fit the ISSGPR kernel hyperparameters to a flight log (log marginal likelihood)",
    ),
    "fit-process-noise": (
        "repc_companion.adaptation.process_noise_command",
        "measure the model error k steps ahead on a flight log against the tube's process noise",
    ),
    "report": ("repc_companion.report.command", "plots and summary.md of one flight log"),
    "logs": ("repc_companion.report.logs_command",
             "one line per flight log: how each flight ended, cut short by a crash or not"),
    "monitor": ("repc_companion.monitor.command", "live terminal view of a daemon over Zenoh"),
}


class UserError(Exception):
    """A mistake of the user's (bad file, bad value): printed as one line, exit code 2."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="repc-companion", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, (modname, help_) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_)
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
            continue
        mod.add_arguments(p)
        modules[name] = mod
    args = parser.parse_args(argv)
    if args.command not in modules:
        parser.error(f"subcommand {args.command!r} is not available in this build")
    mod = modules[args.command]
    try:
        rc = int(mod.run(args) or 0)
    except UserError as exc:
        print(f"repc-companion {args.command}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:          # output piped into `head` and the like
        sys.stderr.close()
        return 0
    if argv is None and getattr(mod, "native_threads_left", lambda: False)():
        exit_without_finalization(rc)     # the process's own command line: not in-process
    return rc


def exit_without_finalization(rc: int) -> None:
    """Leave once everything is saved, closed and reported. Interpreter finalization is
    skipped: a native thread still running then (zenoh's runtime, a solver in the worker, a
    zenoh open or close the monitor stopped waiting for) can abort the process ("FATAL:
    exception not rethrown", exit -6, seen in 2 of 54 campaign flights and in the monitor)
    and turn a clean stop into a failure."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(int(rc))


if __name__ == "__main__":
    sys.exit(main())
