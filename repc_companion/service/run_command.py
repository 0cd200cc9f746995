"""`repc-companion run --config PATH`: the daemon (systemd's ExecStart)."""

from __future__ import annotations

import logging
import sys

from repc_companion.cli import exit_without_finalization


def add_arguments(p) -> None:
    p.add_argument("--config", required=True, help="YAML settings (see configs/)")
    p.add_argument("--summary", default=None, help="write run statistics (JSON) here at exit")
    p.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))


def run(args) -> int:
    from repc_companion.cli import UserError
    from repc_companion.config import ConfigError, load_settings

    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        settings = load_settings(args.config)
    except ConfigError as exc:
        raise UserError(str(exc)) from None
    from repc_companion.link.signing import SigningKeyError
    from repc_companion.service.app import run_daemon
    from repc_companion.service.dbstore import DatabasePathError
    from repc_companion.service.logfiles import LogPathError

    try:
        rc = run_daemon(settings, summary_path=args.summary)
    except (LogPathError, DatabasePathError, SigningKeyError) as exc:   # e.g. not writable
        _user_error_exit(str(exc))
    except OSError as exc:   # e.g. the serial device or UDP port is not available
        _user_error_exit(f"link {settings.link.url}: {exc}")
    except ModuleNotFoundError as exc:   # pymavlink opens serial ports with pyserial
        if exc.name != "serial":
            raise
        _user_error_exit(f"link {settings.link.url}: a serial link needs pyserial "
                         "(pip install pyserial)")
    exit_without_finalization(rc)


def _user_error_exit(message: str) -> None:
    """The CLI's one line for a user's mistake and exit 2, without finalization: the
    daemon's threads (solver worker, Zenoh) are up by now, and finalizing with them can abort
    the process (``FATAL: exception not rethrown``) instead of exiting 2."""
    print(f"repc-companion run: {message}", file=sys.stderr)
    exit_without_finalization(2)
