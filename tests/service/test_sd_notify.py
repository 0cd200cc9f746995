"""sd_notify: with a fake NOTIFY_SOCKET the daemon sends READY=1, periodic WATCHDOG=1 (at
least twice per WatchdogSec) and STOPPING=1 on SIGTERM, and exits 0."""

from __future__ import annotations

import itertools
import socket
import threading
import time

from ._daemon import Daemon, wait_until
from ._fake_px4 import FakePX4


def test_ready_watchdog_stopping_over_a_fake_notify_socket(tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(0.05)
    watchdog_usec = 200_000
    got: list[tuple[float, str]] = []

    done = threading.Event()

    def drain() -> None:     # a thread: arrival times stay true while the test waits
        while not done.is_set():
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            got.append((time.monotonic(), data.decode()))

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()

    d = Daemon(tmp_path, env={"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": str(watchdog_usec)})
    ap = FakePX4(d.port).start()
    try:
        d.start()
        # SIGTERM only once the daemon is up (READY=1 comes after its signal handlers are
        # installed; start-up takes seconds on a loaded machine), then ~40 watchdog periods.
        def count(word):
            return sum(ln == word for _t, msg in list(got) for ln in msg.split("\n"))
        assert wait_until(lambda: count("READY=1") or not d.alive(), 60.0), d.output()[-2000:]
        wait_until(lambda: count("WATCHDOG=1") >= 40 or not d.alive(), 30.0)
        assert d.alive(), d.output()[-2000:]
        t_term = time.monotonic()
        rc = d.stop()
        time.sleep(0.3)
    finally:
        d.stop()
        ap.close()
        done.set()
        reader.join(2.0)
        sock.close()
    lines = [(t, ln) for t, msg in got for ln in msg.split("\n")]
    print("\n" + "\n".join(f"{t - got[0][0]:7.3f} {ln}" for t, ln in lines[:6]) + "\n...")
    assert rc == 0
    assert lines and lines[0][1] == "READY=1", lines[:3]
    wd = [t for t, ln in lines if ln == "WATCHDOG=1"]
    assert len(wd) >= 2 * 3           # ~4 s at WatchdogSec/2 = 0.1 s: dozens expected
    gaps = [b - a for a, b in itertools.pairwise(wd)]
    print(f"WATCHDOG=1 x{len(wd)}, max gap {max(gaps) * 1e3:.0f} ms "
          f"(WATCHDOG_USEC {watchdog_usec // 1000} ms)")
    worst = max(range(len(gaps)), key=gaps.__getitem__)
    print(f"worst gap ends at {wd[worst + 1] - got[0][0]:.3f} s")
    assert max(gaps) < watchdog_usec / 1e6          # systemd would never have fired
    stopping = [t for t, ln in lines if ln == "STOPPING=1"]
    assert len(stopping) == 1 and stopping[0] >= t_term
    assert any(ln.startswith("STATUS=") for _t, ln in lines)
