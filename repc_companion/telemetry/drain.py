"""The background threads' queue drain (publisher, flight log): one item at a time."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Iterator


def drain(queue: deque, lock, owner) -> Iterator:
    """Yield the items of ``queue`` (appended under ``lock`` by the loop) oldest first.

    Before each item ``owner.gate.wait()`` runs when ``owner.gate`` is set (the service's
    quiet window: keep out of the control loop's latency path); after each item the thread
    yields the GIL, so the control loop never waits behind a burst.
    """
    while queue:
        gate = owner.gate
        if gate is not None:
            gate.wait()
        with lock:
            if not queue:
                return
            item = queue.popleft()
        yield item
        time.sleep(0)
