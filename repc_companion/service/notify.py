"""systemd notification protocol (sd_notify) over $NOTIFY_SOCKET, without libsystemd.

``Notifier.send("READY=1")`` etc. is a no-op when the service was not started by systemd (no
socket). Datagrams are sent non-blocking; a failure is counted, never raised.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    def __init__(self, address: str | None = None):
        addr = os.environ.get("NOTIFY_SOCKET") if address is None else address
        self.address = None
        self.errors = 0
        self.sent = 0
        self._sock = None
        if addr:
            if addr.startswith("@"):          # abstract namespace socket
                addr = "\0" + addr[1:]
            self.address = addr
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def send(self, *lines: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(lines).encode(), self.address)
            self.sent += 1
            return True
        except OSError:
            self.errors += 1
            return False

    def ready(self, status: str = "") -> bool:
        return self.send("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.send(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.send("STOPPING=1")

    @staticmethod
    def watchdog_interval_s() -> float | None:
        """Half of systemd's WatchdogSec (from $WATCHDOG_USEC), or None when not supervised."""
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        if not usec or (pid and int(pid) != os.getpid()):
            return None
        try:
            return max(0.01, int(usec) / 2e6)
        except ValueError:
            return None

    def close(self):
        if self._sock is not None:
            self._sock.close()
            self._sock = None
