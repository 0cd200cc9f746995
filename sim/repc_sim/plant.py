"""The SITL plant program: world + MAVLink endpoint + truth log, in lockstep or real time.

Lockstep: simulated time starts when the first SET_ATTITUDE_TARGET arrives (until then the plant
is frozen at t = 0, answers commands and re-sends HEARTBEAT and the state once per wall second).
Then, for every step k, the plant sends the state messages of step k and waits for a setpoint;
when one arrives (or ``lockstep_timeout_s`` of wall time passes: a lost setpoint, counted) it
advances one control period (0.01 s). While setpoints stay away it advances at real-time pace
until one arrives again. Deterministic for a seed and a deterministic companion.
Real time: one control period per 10 ms of the monotonic clock; setpoints apply when they arrive.
"""

from __future__ import annotations

import gc
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from repc_sim.endpoint import MavlinkEndpoint
from repc_sim.errors import bad_value
from repc_sim.scenario import Scenario
from repc_sim.truthlog import TruthLogWriter
from repc_sim.world import World

DEFAULT_MAVLINK_URL = "udpout:127.0.0.1:14540"
DEFAULT_LOCKSTEP_TIMEOUT_S = 0.05


@dataclass
class RunStats:
    """Outcome of a run: simulated and wall seconds, speed-up, lost setpoints, I/O counters."""

    sim_s: float
    wall_s: float
    steps: int
    lost_setpoints: int
    overruns: int
    counters: dict = field(default_factory=dict)
    cpu_s: float = 0.0

    @property
    def speedup(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")


class SimPlant:
    """One plant instance.

    Parameters
    ----------
    scenario : validated :class:`Scenario`. flavour : 'px4' | 'ardupilot' | None (scenario's).
    seed : RNG seed. mavlink_url : pymavlink URL (default ``udpout:127.0.0.1:14540``).
    lockstep : lockstep mode. truth_log : MCAP path or None. lockstep_timeout_s : wall seconds
    to wait for a setpoint before counting it lost. log : function for the start/summary lines.
    """

    def __init__(
        self,
        scenario: Scenario,
        flavour: str | None = None,
        seed: int = 0,
        mavlink_url: str = DEFAULT_MAVLINK_URL,
        lockstep: bool = False,
        truth_log: str | None = None,
        lockstep_timeout_s: float = DEFAULT_LOCKSTEP_TIMEOUT_S,
        log: Callable[[str], None] = print,
        params: dict[str, float] | None = None,
    ):
        flavour = flavour or scenario.autopilot.flavour
        if flavour not in ("px4", "ardupilot"):
            raise bad_value("flavour", flavour, "expected 'px4' or 'ardupilot'")
        if not mavlink_url.startswith(("udpin:", "udpout:", "udp:", "tcp:", "tcpin:")):
            raise bad_value(
                "mavlink", mavlink_url, "expected a pymavlink URL like udpout:127.0.0.1:14540"
            )
        if not lockstep_timeout_s > 0:
            raise bad_value("lockstep_timeout_s", lockstep_timeout_s, "must be > 0")
        self.scenario = scenario
        self.flavour = flavour
        self.lockstep = lockstep
        self.lockstep_timeout_s = lockstep_timeout_s
        self.world = World(scenario, flavour, seed, params)
        try:
            self.endpoint = MavlinkEndpoint(mavlink_url, self.world, lockstep)
        except (OSError, ValueError, IndexError) as err:
            why = getattr(err, "strerror", None) or str(err) or type(err).__name__
            raise bad_value("mavlink", mavlink_url, f"cannot open ({why})") from None
        try:
            self.truth = (
                TruthLogWriter(truth_log, self.world.vehicle.vehicle_id) if truth_log else None
            )
        except OSError as err:
            self.endpoint.close()
            raise bad_value("truth_log", truth_log, f"cannot write ({err.strerror})") from None
        self._log = log
        self._stop = threading.Event()
        self._events_done = 0
        self.lost_setpoints = 0
        self.overruns = 0

    def stop(self) -> None:
        """Ask :meth:`run` to finish (thread- and signal-safe)."""
        self._stop.set()

    def describe(self) -> str:
        """The one start-up line: where the plant sends / listens."""
        url = self.endpoint.url
        listens = url.startswith(("udpin:", "udp:", "tcpin:"))  # pymavlink: udp: = udpin:
        verb = "listening on" if listens else "sending to"
        mode = f"lockstep (timeout {self.lockstep_timeout_s:g} s)" if self.lockstep else "real time"
        return (
            f"repc-sim: scenario {self.scenario.name}, {self.flavour}, vehicle "
            f"{self.world.vehicle.vehicle_id}, MAVLink 2 sys 1 comp 1 {verb} {url}, {mode}"
        )

    # ------------------------------------------------------------------ one period
    def _record(self) -> None:
        ap = self.world.autopilot
        for t_s, text in ap.events[self._events_done :]:
            self.endpoint.send_statustext(text)
            if self.truth is not None:
                self.truth.event(t_s, text)
        self._events_done = len(ap.events)
        if self.truth is not None:
            self.truth.write(self.world.truth_record())

    def _advance(self) -> None:
        self.world.step()
        # State out first: in lockstep the companion computes its answer while we log.
        self.endpoint.send_streams()
        self._record()

    # ------------------------------------------------------------------ loops
    def run(self, duration_s: float | None = None) -> RunStats:
        """Run until ``duration_s`` of simulated time (None: the scenario's) or :meth:`stop`."""
        duration = self.scenario.duration_s if duration_s is None else duration_s
        self._log(self.describe())
        n_steps = round(duration / self.world.dt_s)
        # What start-up allocated is never garbage: keep the cyclic collector's full passes
        # (tens of ms on this heap, a gap in the 100 Hz state stream) to what the run adds.
        gc.collect()
        gc.freeze()
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        try:
            self._record()
            self.endpoint.send_streams()
            if self.lockstep:
                wall0 = self._wait_first_setpoint()
                cpu0 = time.process_time()
                self._run_lockstep(n_steps)
            else:
                self._run_realtime(n_steps)
        finally:
            wall = time.monotonic() - wall0
            cpu = time.process_time() - cpu0
            self.close()
        stats = RunStats(
            self.world.t_s,
            wall,
            self.world.step_index,
            self.lost_setpoints,
            self.overruns,
            dict(self.endpoint.counters),
            cpu,
        )
        self._log(
            f"repc-sim: done, {stats.sim_s:.2f} s simulated in {stats.wall_s:.2f} s wall "
            f"(speed-up {stats.speedup:.1f}x, plant cpu {stats.cpu_s:.2f} s), "
            f"{stats.lost_setpoints} lost setpoints, "
            f"rx {stats.counters.get('rx', 0)} bad {stats.counters.get('rx_bad', 0)} "
            f"errors {stats.counters.get('rx_error', 0)}"
        )
        return stats

    def _wait_first_setpoint(self) -> float:
        ep = self.endpoint
        ep.setpoints = 0
        next_beat = time.monotonic() + 1.0
        while not self._stop.is_set():
            ep.wait(min(0.1, max(next_beat - time.monotonic(), 0.0)))
            if ep.poll() > 0:
                break
            if time.monotonic() >= next_beat:
                next_beat += 1.0
                ep.send_streams()  # step 0: every stream, HEARTBEAT included
        return time.monotonic()

    def _run_lockstep(self, n_steps: int) -> None:
        ep = self.endpoint
        got = True  # the first setpoint is already in
        streaming = True
        while self.world.step_index < n_steps and not self._stop.is_set():
            if not got:
                # The first missing setpoint waits the full timeout; while none arrive after
                # that, time runs at real-time pace (autopilot-side modes and failsafes play out
                # naturally, HEARTBEAT stays ~1 Hz of wall time) until a setpoint resumes lockstep.
                wait_s = (
                    self.lockstep_timeout_s
                    if streaming
                    else min(self.lockstep_timeout_s, self.world.dt_s)
                )
                deadline = time.monotonic() + wait_s
                while not self._stop.is_set():
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        break
                    # select first: the answer is rarely in yet, and every empty read costs
                    if ep.wait(remaining) and ep.poll() > 0:
                        got = True
                        break
                if not got:
                    self.lost_setpoints += 1
            streaming = got
            self._advance()
            got = False

    def _run_realtime(self, n_steps: int) -> None:
        ep = self.endpoint
        dt = self.world.dt_s
        next_t = time.monotonic() + dt
        while self.world.step_index < n_steps and not self._stop.is_set():
            ep.poll()
            while True:
                remaining = next_t - time.monotonic()
                if remaining <= 0:
                    break
                if ep.wait(remaining):
                    ep.poll()
            self._advance()
            next_t += dt
            if time.monotonic() - next_t > 0.1:
                self.overruns += 1
                next_t = time.monotonic() + dt

    def close(self) -> None:
        """Flush and close the truth log and the MAVLink port (idempotent)."""
        if self.truth is not None:
            self.truth.close()
        self.endpoint.close()


def run_plant(scenario: Scenario, duration_s: float | None = None, **kwargs) -> RunStats:
    """Build a :class:`SimPlant` (kwargs as its constructor) and run it in this thread."""
    return SimPlant(scenario, **kwargs).run(duration_s)


def start_plant_thread(plant: SimPlant, duration_s: float | None = None) -> threading.Thread:
    """Run ``plant`` in a daemon thread (stop with ``plant.stop(); thread.join()``)."""
    th = threading.Thread(target=plant.run, args=(duration_s,), daemon=True, name="repc-sim")
    th.start()
    return th


def plant_command(*args: str) -> list[str]:
    """argv to start the plant as a subprocess: ``[sys.executable, -m, repc_sim, *args]``."""
    return [sys.executable, "-m", "repc_sim", *args]
