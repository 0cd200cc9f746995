"""The state stream's rate (SET_MESSAGE_INTERVAL) is asked again while no state sample comes
with the autopilot there: the request was lost, or the autopilot rebooted and forgot it.
Before, it was asked once a process: the daemon then sat in IDLE until restarted."""

from __future__ import annotations

import time

from ._daemon import Daemon
from ._fake_px4 import FakePX4

MAV_CMD_SET_MESSAGE_INTERVAL = 511


def test_the_rate_is_asked_again_until_the_stream_comes(tmp_path):
    d = Daemon(tmp_path, {"loop": {"start": "on_arm"}})
    ap = FakePX4(d.port)
    ap.stream_odometry = False                 # a rebooted autopilot: no stream until asked
    ap.start()
    try:
        d.start()
        first = ap.wait(lambda: ap.commands(MAV_CMD_SET_MESSAGE_INTERVAL), 60.0)
        assert first, d.output()[-2000:]
        t0 = first[0][0]
        again = ap.wait(lambda: len(ap.commands(MAV_CMD_SET_MESSAGE_INTERVAL)) >= 3, 8.0)
        assert again, len(ap.commands(MAV_CMD_SET_MESSAGE_INTERVAL))
        times = [t for t, _m in ap.commands(MAV_CMD_SET_MESSAGE_INTERVAL)]
        assert 1.8 < times[1] - t0 < 3.5 and 1.8 < times[2] - times[1] < 3.5, times
        ap.stream_odometry = True              # the stream is back: no more requests
        time.sleep(1.0)
        n = len(ap.commands(MAV_CMD_SET_MESSAGE_INTERVAL))
        time.sleep(3.0)
        assert len(ap.commands(MAV_CMD_SET_MESSAGE_INTERVAL)) == n
        assert d.alive()
    finally:
        d.stop()
        ap.close()
    assert d.summary()["rate_requests"] >= 3
