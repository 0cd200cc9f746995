"""The companion daemon: asyncio wiring of link, control cycle, worker, telemetry, persistence.

The 100 Hz loop runs on deadlines of the monotonic clock (``loop.trigger: deadline``) or, against
a lockstep simulator, once per new state sample (``loop.trigger: state``). Each cycle reads the
newest ODOMETRY, runs ``ControlCycle`` and sends SET_ATTITUDE_TARGET; nothing in it waits on a
solver (worker thread), on Zenoh (bounded queue, background thread), or on disk (background
writers). Latency (state in -> setpoint out) and lateness are recorded every cycle.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import sys
import time
from pathlib import Path

from repc_companion.config import Settings
from repc_companion.control.persistence import problem_signature
from repc_companion.link import codec
from repc_companion.link.connection import MavlinkConnection
from repc_companion.link.position_source import PositionSourceReader
from repc_companion.link.state_source import StateSource
from repc_companion.service.cycle import ControlCycle, CycleInputs
from repc_companion.service.dbstore import DatabaseStore
from repc_companion.service.event_args import EventArgs
from repc_companion.service.gcpacer import GcPacer
from repc_companion.service.logfiles import LogPathError, prepare_log_path
from repc_companion.service.model_error_events import ModelErrorEvents
from repc_companion.service.noise_events import NoiseSourceEvents
from repc_companion.service.notify import Notifier
from repc_companion.service.quiet import QuietWindow
from repc_companion.service.stats import Ring
from repc_companion.service.storage_events import FailureReports
from repc_companion.service.supervisor import Command, State
from repc_companion.service.worker import SolveWorker
from repc_companion.telemetry import schema
from repc_companion.telemetry.mcap_log import FLIGHT_METADATA, FlightLog
from repc_companion.telemetry.publisher import TelemetryPublisher

log = logging.getLogger("repc_companion")


def pin_blas_threads() -> None:
    """One OpenBLAS/MKL thread: the loop's small matrices gain nothing from more and lose
    to their wake-ups (must run before numpy first loads its BLAS)."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    threadpool_limits(1)


#: States in which a stopping daemon hands the vehicle back (it was being commanded).
_HAND_BACK_AT_SHUTDOWN = (State.PREFLIGHT, State.ARMING, State.TAKEOFF, State.MISSION,
                          State.HOLD, State.HANDBACK, State.LANDING)
_SHUTDOWN_HANDBACK_S = 3.0     # the hand-back's wait at shutdown (systemd allows 15 s)
_SHUTDOWN_RETRY_S = 0.5        # its resend period (the supervisor's command_retry_s)
_RATE_RETRY_S = 2.0            # no state sample this long: the stream's rates asked again


class CompanionApp:
    def __init__(self, settings: Settings, *, summary_path: str | None = None):
        self.s = settings
        self.cycle = ControlCycle(settings)
        self.source = StateSource.from_settings(settings)  # ODOMETRY or LOCAL_POSITION_NED
        self.vo_reader = PositionSourceReader(settings.link.vo_component_id,
                                              settings.link.vo_max_age_s,
                                              settings.link.vo_system_id)
        c = settings.controller
        self.model_error_events = ModelErrorEvents(c.horizon * c.dt_s)
        self.noise_events = NoiseSourceEvents(settings.link.vo_component_id,
                                              settings.link.vo_max_age_s)
        self.ctrl = self.cycle.ctrl
        per = settings.persistence
        self.store = DatabaseStore(settings.database_path, problem_signature(settings.controller),
                                   per.save_period_s, per.save_after_change_s)
        self.summary_path = summary_path
        self.worker = SolveWorker(self.ctrl.make_solver(),
                                  latency_cycles=settings.loop.solve_latency_cycles)
        self.notifier = Notifier()
        self.gc = GcPacer()               # garbage collection after the send, not in a cycle
        # the telemetry and flight-log threads keep off the interpreter near the next sample
        self.quiet = QuietWindow() if settings.loop.quiet_guard_ms > 0 else None
        self.cycle_us = Ring()
        self.state_to_setpoint_us = Ring()   # state datagram seen -> setpoint sent
        # ... and its parts: datagram seen -> cycle start (parse, decode, wake-up), the cycle's
        # computation, the setpoint's encode + send.
        self.parts_us = {"read": Ring(), "compute": Ring(), "send": Ring()}
        # ... and from the datagram's arrival at the host (the kernel's receive timestamp,
        # UDP fast path): the same plus the kernel's wake-up of the process ("wake")
        self.arrival_to_setpoint_us = Ring()
        self.arrival_wake_us = Ring()
        self.query_us = Ring()
        self.late_ms = Ring()
        self.deadline_misses = 0
        self.fallback_cycles = 0          # trigger: state, cycles run without a new sample
        self.rate_requests = 0            # SET_MESSAGE_INTERVAL rounds (re-asked if no state)
        self._rates_asked_s = 0.0
        self._acked: set = set()
        self._rejected: set = set()
        self._cmd_ids: dict[int, set] = {}   # MAV_CMD id -> supervisor commands sent with it
        self._cmds_sent: dict[str, int] = {}   # supervisor command -> times sent
        self._param_task = None               # the preflight parameter check (after discovery)
        self._hb_t_ap = None   # autopilot-clock time of the last heartbeat (heartbeat_clock)
        self._events_out = 0
        self._degraded_reported = False
        self._db_failures = FailureReports("database_save_failed",
                                           f"experience database {self.store.path}")
        self._log_failures: FailureReports | None = None     # with the flight log
        self._log_drops: FailureReports | None = None        # ... and its queue overflowing
        self._log_drop_text = ""
        self._flavour_reported = False
        self._db_rev = -1
        self._tube_logged_k = None    # the sample index of the tube last logged
        self._t_offset = None
        self._t_ap = 0.0     # autopilot clock (its time_usec + time since the sample arrived)
        self._state_new = False   # a state sample arrived since the last cycle
        self._cycle_here = False  # trigger: state -> the listener runs the cycle
        self._cycles_here = 0     # cycles the listener ran since the loop last woke
        self._cycle_error = None  # an exception of a listener-run cycle, for run() to raise
        self._state_pending = False  # a sample arrived in this reader wake-up (trigger: state)
        self.stale_skipped = 0    # queued samples superseded by a newer one before a cycle
        self._wake = None         # the future the loop waits on (trigger: state)
        self.pub = None
        self.flog = None
        self.conn = None
        self.healthy = False

    # ------------------------------------------------------------------ events
    def _event(self, t_s: float, kind: str, message: str, severity: str = "info", data=None):
        payload = schema.event_message(t_s, kind=kind, message=message, severity=severity,
                                       data=data)
        if self.pub is not None:
            self.pub.publish_event(payload)
        if self.flog is not None:
            self.flog.write("events", payload)
        level = {"info": logging.INFO, "warning": logging.WARNING}.get(severity, logging.ERROR)
        log.log(level, "%s: %s", kind, message)
        self._events_out += 1

    # ------------------------------------------------------------------ commands
    def _command_pair(self, cmd: Command) -> tuple | None:
        """The (MAV_CMD, params) of a supervisor command, booked (its ACK maps back to it; the
        summary's commands_sent); None for one this daemon does not send."""
        flavour = self.s.supervisor.autopilot
        if cmd == Command.SET_MODE_OFFBOARD:
            pair = codec.cmd_offboard(flavour)
        elif cmd == Command.ARM:
            pair = codec.cmd_arm(True)
        elif cmd == Command.DISARM:
            pair = codec.cmd_arm(False)
        elif cmd == Command.LAND:
            pair = codec.cmd_land()
        elif cmd == Command.HOLD:
            pair = codec.cmd_hold(flavour)
        else:
            return None
        self._cmd_ids.setdefault(pair[0], set()).add(cmd)
        self._cmds_sent[cmd.value] = self._cmds_sent.get(cmd.value, 0) + 1
        log.debug("command %s -> MAV_CMD %d %s", cmd.value, pair[0], pair[1])
        return pair

    def _send_command(self, cmd: Command) -> None:
        pair = self._command_pair(cmd)
        if pair is not None:
            self.conn.send_command_long(pair[0], pair[1])

    def _on_ack(self, ack: codec.CommandAck, _t_rx: float) -> None:
        cmds = self._cmd_ids.get(ack.command, set())
        log.debug("ack of MAV_CMD %d: result %d", ack.command, ack.result)
        target = self._acked if ack.result in (0, 5) else self._rejected
        target.update(cmds)

    # ------------------------------------------------------------------ preflight
    async def _check_params(self) -> None:
        """Read the parameters the flight depends on; the supervisor judges and gates."""
        sup = self.s.supervisor
        self.cycle.sup.set_param_check(await self.conn.read_params(
            sup.required_params, sup.autopilot, timeout_s=sup.param_timeout_s,
            retries=sup.param_retries))

    # ------------------------------------------------------------------ start-up
    def _warm_up(self) -> None:
        """Build the controller's caches and the solvers' first solves before flying (they
        took 20-150 ms in the first controlled cycles: deadline misses at take-off)."""
        t0 = time.monotonic()
        x, cov = self.cycle.warm_up_state()
        reqs = self.ctrl.warm_up(x, cov, self.s.controller.meas_noise)
        if reqs:
            self.worker.warm_up(reqs[0])
        log.info("controller warmed up in %.0f ms", (time.monotonic() - t0) * 1e3)

    # ------------------------------------------------------------------ scheduling
    def _set_realtime(self, priority: int) -> None:
        """SCHED_FIFO at ``priority`` for this (the loop's) thread; the threads started before
        (telemetry, flight log, solver worker) keep theirs, so none of them preempts a cycle."""
        if priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:   # no right, or no such policy here
            self._event(self._t_ap, "realtime_unavailable",
                        f"loop.realtime_priority {priority}: SCHED_FIFO refused ({exc}); the "
                        "loop runs with the default scheduling", "warning")
            return
        self._event(self._t_ap, "realtime", f"control loop thread at SCHED_FIFO {priority}")

    # ------------------------------------------------------------------ clock
    def _on_heartbeat(self, _hb, t_rx: float) -> None:
        """Autopilot-clock time of a heartbeat: the newest state sample's time plus the wall
        time since it arrived (supervisor.heartbeat_clock: autopilot)."""
        slot = self.conn.latest(self.source.marker)
        if slot is not None:
            self._hb_t_ap = slot.value.time_usec * 1e-6 + (t_rx - slot.t_rx_s)

    def _heartbeat_age(self, hb_slot, state_slot, t_start: float) -> float | None:
        """Wall age of the heartbeat, or with heartbeat_clock autopilot its age on the state
        samples' clock (a starved lockstep plant's simulated time stands still).
        ``state_slot``: this cycle's newest state sample (its time and arrival)."""
        if hb_slot is None:
            return None
        if self.s.supervisor.heartbeat_clock != "autopilot" or self._hb_t_ap is None \
                or state_slot is None:
            return t_start - hb_slot.t_rx_s
        return (state_slot.value.time_usec * 1e-6 + (t_start - state_slot.t_rx_s)
                - self._hb_t_ap)

    def _now(self, odom_slot, arrival: bool, mono: float, deadline: float | None) -> float:
        """Supervisor/mission clock. Deadline mode: the cycle's deadline on the monotonic grid
        (its start if it has none), so that consecutive cycles are one period apart and the
        next cycle's reference, formed after the send, is the one it uses. State mode: the autopilot
        clock, so that simulated time rules in lockstep: on a cycle triggered by a sample, the
        sample's own time (the reference is evaluated where the estimate is); on a fallback
        cycle, the sample's time plus the wall time since it arrived. Telemetry and the
        flight log always carry the autopilot clock, which lines up with the autopilot's (and
        the plant's truth) logs. ``mono``: the cycle's start (monotonic s)."""
        if odom_slot is not None:
            t_ap = odom_slot.value.time_usec * 1e-6
            if not arrival:
                t_ap += mono - odom_slot.t_rx_s
            self._t_ap = max(self._t_ap, t_ap)
        if self.s.loop.trigger != "state":
            return mono if deadline is None else deadline
        return self._t_ap

    def _report_noise_source(self) -> None:
        """An event when V's source changes (after the send: off the latency path)."""
        self._emit(self._t_ap, self.noise_events.update(
            self.cycle.noise_source, self.vo_reader.message, self._t_ap))

    # ------------------------------------------------------------------ one cycle
    def _one_cycle(self, deadline: float | None, arrival: bool = False) -> None:
        """One cycle. ``deadline``: when it should have started (monotonic s; a state-
        triggered cycle's is the arrival of its sample), for the lateness statistics."""
        t_start = time.monotonic()
        conn = self.conn
        odom_slot = self.source.latest(conn)
        if arrival and odom_slot is not None:
            deadline = odom_slot.t_rx_s
        hb_slot = conn.latest(codec.Heartbeat)
        now = self._now(odom_slot, arrival, t_start, deadline)
        if hb_slot is not None and hb_slot.value.flavour != self.s.supervisor.autopilot:
            # Mode numbers differ per flavour (PX4's OFFBOARD request is ArduCopter's RTL):
            # an autopilot of the other flavour is never commanded (treated as absent).
            if not self._flavour_reported:
                self._flavour_reported = True
                self._event(self._t_ap, "autopilot_mismatch",
                            f"autopilot reports {hb_slot.value.flavour!r}, configured "
                            f"supervisor.autopilot is {self.s.supervisor.autopilot!r}: "
                            "not commanding it", "error")
            hb_slot = None
        inp = CycleInputs(
            odometry=odom_slot.value if odom_slot else None,
            odometry_age_s=(t_start - odom_slot.t_rx_s) if odom_slot else None,
            heartbeat=hb_slot.value if hb_slot else None,
            heartbeat_age_s=self._heartbeat_age(hb_slot, odom_slot, t_start),
            vo=self.vo_reader.latest(conn, t_start),
            acked=_frozen(self._acked), rejected=_frozen(self._rejected))
        out = self.cycle.run(now, inp)
        t_out = time.monotonic()
        if out.setpoint is not None:
            conn.send_attitude_target(out.setpoint[0], out.setpoint[1], type_mask=7)
        elif self.s.loop.trigger == "state":
            # Lockstep tick: a setpoint that ignores attitude, rates and thrust lets a lockstep
            # plant advance while we do not command (an autopilot ignores it).
            conn.send_lockstep_tick()
        t_sent = time.monotonic()
        if self.quiet is not None:
            self._open_quiet(deadline, odom_slot if arrival else None, t_sent)
        if deadline is not None:        # (booked after the send: off the latency path)
            late = (t_start - deadline) * 1e3
            self.late_ms.add(late)
            if late > self.s.loop.deadline_miss_ms:
                self.deadline_misses += 1
        self.cycle.after_send()
        self._report_noise_source()
        if out.command is not None:
            self._send_command(out.command)
        for ev in out.events:
            sev = ev.severity.value
            self._event(self._t_ap, ev.kind, ev.message,
                        sev if sev in schema.SEVERITIES else "error",
                        {"from": ev.from_state.value if ev.from_state else None,
                         "to": ev.to_state.value if ev.to_state else None})
        # New controllers: hand misses to the worker, merge finished solves (never wait; in
        # lockstep SITL with loop.solve_latency_cycles, the ones due now).
        for req in self.ctrl.take_requests():
            self.worker.submit(req)
        for res in self.worker.results():
            self.ctrl.merge(res)
        if out.control is not None and odom_slot is not None:
            state_mode = self.s.loop.trigger == "state"
            cyc = (t_sent - odom_slot.t_rx_s) * 1e6 if state_mode else (t_sent - t_start) * 1e6
            if state_mode and not arrival:
                # A fallback cycle: no sample came within loop.state_timeout_s (the source
                # is late), so there is no state-in -> setpoint-out; counted on its own.
                self.fallback_cycles += 1
            else:
                self.cycle_us.add(cyc)
                self.state_to_setpoint_us.add((t_sent - odom_slot.t_rx_s) * 1e6)
            if arrival:
                parts = self.parts_us
                parts["read"].add((t_start - odom_slot.t_rx_s) * 1e6)
                parts["compute"].add((t_out - t_start) * 1e6)
                parts["send"].add((t_sent - t_out) * 1e6)
                t_arr = conn.last_arrival_s
                if t_arr is not None and t_arr <= odom_slot.t_rx_s:
                    self.arrival_to_setpoint_us.add((t_sent - t_arr) * 1e6)
                    self.arrival_wake_us.add((odom_slot.t_rx_s - t_arr) * 1e6)
            self.query_us.add(out.control["query_us"])
            out.control["cycle_us"] = cyc
            # repc.v1 extension: where this cycle's latency went, and when (monotonic s)
            out.extra = {"read_us": (t_start - odom_slot.t_rx_s) * 1e6, "t_mono_s": t_start}
        self._publish(self._t_ap, out)
        self.gc.after_send()
        self.healthy = True

    def _open_quiet(self, deadline, arrived, t_sent: float) -> None:
        """The helpers' window after this cycle: until the next sample (its arrival one
        period after this one's) or deadline is due, less loop.quiet_guard_ms; a fallback
        cycle (no sample came) opens one period from now."""
        period = 1.0 / self.s.loop.rate_hz
        base = arrived.t_rx_s if arrived is not None else (
            deadline if self.s.loop.trigger != "state" and deadline is not None else t_sent)
        self.quiet.open_until(base + period - self.s.loop.quiet_guard_ms * 1e-3)

    def _publish(self, now: float, out) -> None:
        if not self._degraded_reported and self.pub.state == "degraded":
            self._degraded_reported = True
            self._event(now, "telemetry_degraded", f"telemetry degraded: {self.pub.error}",
                        "warning", {"mode": self.s.telemetry.mode})
        self._emit(now, self._db_failures.update(now, self.store.save_failures,
                                                 self.store.last_error))
        self._report_log(now)
        if out.state is not None:
            st = schema.state_message(now, cov_source=self.source.cov_source, **out.state)
            self.pub.publish_state(st)
            if self.flog is not None:
                self.flog.write("state", st)
        if out.control is not None:
            cm = schema.control_message(now, **out.control)
            cm["lap"] = out.lap          # repc.v1 extension: mission lap (-1 during takeoff)
            if out.model_error_ratio is not None:   # repc.v1 extension: W checked in flight
                cm["model_error_ratio"] = out.model_error_ratio
                self._emit(now, self.model_error_events.update(out.model_error_ratio, now))
            cm.update(out.extra or {})
            self.pub.publish_control(cm)
            if self.flog is not None:
                self.flog.write("control", cm)
        if out.tube is not None:
            tm = schema.tube_message(now, alpha=self.ctrl.s.alpha, **out.tube)
            self.pub.publish_tube(tm)
            if self.flog is not None and self._tube_log_due(now):
                self.flog.write("tube", tm)
        db = self.ctrl.db
        if db.changes != self._db_rev:
            self._db_rev = db.changes
            db_msg, snapshot = self._db_messages(now)
            self.pub.publish_db(db_msg)
            self.pub.set_db_snapshot(snapshot)
            if self.flog is not None:
                self.flog.write("db", db_msg)
        self.store.save_if_due(db, time.monotonic())

    def _tube_log_due(self, now: float) -> bool:
        """One tube per 0.1 s into the flight log: the cycle of the sample whose time is a
        multiple of 10 periods (the autopilot's clock, ``now`` its time plus the moments
        since it arrived). Not every 10th cycle: how many cycles ran before the flight
        depends on the machine, and with it which samples a lockstep flight logged (and the
        bound a campaign's fixed-bound flight takes from that log)."""
        k = round(now * self.s.loop.rate_hz)
        if k % 10 or k == self._tube_logged_k:
            return False
        self._tube_logged_k = k
        return True

    def _report_log(self, now: float) -> None:
        """Flight-log write errors and records dropped (the writer behind a slow or stalled
        disk, its queue full) as events, rate-limited like the database's save failures."""
        if self._log_failures is None:
            return
        self._emit(now, self._log_failures.update(now, self.flog.errors, self.flog.last_error))
        self._emit(now, self._log_drops.update(now, self.flog.dropped, self._log_drop_text))

    def _emit(self, t_s: float, ev: EventArgs | None) -> None:
        """Publish what a pure reporter returned (nothing for None)."""
        if ev is not None:
            self._event(t_s, ev.kind, ev.message, ev.severity, ev.data)

    def _db_messages(self, now: float) -> tuple[dict, dict]:
        """The ``db`` message and the ``db/snapshot`` reply, from one pass over the table."""
        db = self.ctrl.db
        return schema.db_messages(now, revision=db.changes, capacity=db.capacity,
                                  layout=self.store.signature, rows=db.rows())

    # ------------------------------------------------------------------ state trigger
    def _on_state(self, *_):
        """A new state sample (link listener). While the loop runs with ``loop.trigger:
        state`` its cycle runs when the reader's wake-up is done (``_on_read_done``): right
        after this datagram, and once for the newest sample when several were queued."""
        if self._cycle_here:
            if self._state_pending:
                self.stale_skipped += 1     # a newer sample came before the cycle ran
            self._state_pending = True
            return
        self._state_new = True
        self._wake_loop()

    def _on_read_done(self) -> None:
        """After a reader wake-up: the cycle of its newest state sample, without an
        event-loop round trip. An exception of the cycle is kept and raised by the loop
        (never swallowed by the link's listener guard)."""
        if not self._state_pending:
            return
        self._state_pending = False
        if self._cycle_here and self._cycle_error is None:
            try:
                self._one_cycle(None, arrival=True)
            except BaseException as exc:   # re-raised by run(): the daemon stops on a bug
                self._cycle_error = exc
            self._cycles_here += 1
        else:
            self._state_new = True
        self._wake_loop()

    def _wake_loop(self) -> None:
        fut = self._wake
        if fut is not None and not fut.done():
            fut.set_result(None)

    async def _wait_state(self, fallback_s: float) -> str:
        """Until a state sample arrived or the monotonic time ``fallback_s``: "ran" (its cycle
        ran in ``_on_state``), "pending" (it came while no cycle runs in the listener, e.g.
        before the loop started: the caller runs it) or "timeout". One future and one timer
        handle: no task per cycle, nothing left behind."""
        if not self._state_new and not self._cycles_here:
            loop = asyncio.get_running_loop()
            fut = loop.create_future()
            self._wake = fut
            timer = loop.call_later(max(0.0, fallback_s - time.monotonic()), _release, fut)
            try:
                await fut
            finally:
                timer.cancel()
                self._wake = None
        if self._cycle_error is not None:
            raise self._cycle_error
        outcome = ("ran" if self._cycles_here else "pending" if self._state_new
                   else "timeout")
        self._state_new = False
        self._cycles_here = 0
        return outcome

    def _open_flight_log(self) -> str:
        """The flight log at ``log.path``, an earlier one moved aside first (never
        overwritten); returns the event text for that ("" when there was none). Raises
        :class:`LogPathError` naming the path."""
        lg = self.s.log
        moved, deleted = prepare_log_path(lg.path, lg.keep)
        try:
            # the MCAP topics are the telemetry's keys (telemetry.vehicle_id, vehicle.id unless
            # set apart)
            self.flog = FlightLog(lg.path, self.s.telemetry.vehicle_id,
                                  metadata={FLIGHT_METADATA: {"config": json.dumps(
                                      self.s.flight_config())}},
                                  flush_period_s=lg.flush_period_s,
                                  fsync_period_s=lg.fsync_period_s)
        except OSError as exc:
            raise LogPathError(f"log.path {lg.path!r}: {exc.strerror or exc}") from None
        self.flog.gate = self.quiet
        self._log_failures = FailureReports("log_error", f"flight log {lg.path}")
        self._log_drops = FailureReports("log_dropped", f"flight log {lg.path}")
        self._log_drop_text = ("records dropped: the writer is behind the disk (its queue of "
                               f"{self.flog.queue_size} full), the oldest queued go first")
        if moved is None:
            return ""
        gone = (f"; deleted the {len(deleted)} oldest (log.keep {lg.keep})" if deleted
                else "")
        return f"the earlier flight log {lg.path} was moved to {moved}{gone}"

    # ------------------------------------------------------------------ run
    async def run(self, stop: asyncio.Event) -> int:
        s = self.s
        _n, msg = self.store.load_into(self.ctrl.db) if s.persistence.load else (0, "not loaded")
        self.store.mark_saved(self.ctrl.db.changes, time.monotonic())
        log_note = self._open_flight_log() if s.log.path else ""
        self.pub = TelemetryPublisher(s.telemetry)
        self.pub.gate = self.quiet
        self.store.gate = self.quiet
        self._event(0.0, "startup", msg)
        if log_note:
            self._event(0.0, "log_rotated", log_note)
        self.conn = MavlinkConnection(s.link.url, s.link.source_system,
                                      source_component=s.link.source_component,
                                      signing_key_path=s.link.signing_key,
                                      target_system=s.link.target_system)
        try:
            await self.conn.open()
        except BaseException:
            # Nothing flew: close the flight log (a valid MCAP, not a truncated file) and the
            # telemetry session; the database file stays untouched.
            if self.flog is not None:
                self.flog.close()
            self.pub.close()
            self.notifier.close()
            raise
        self.conn.subscribe(codec.CommandAck, self._on_ack)
        self.conn.subscribe(codec.Heartbeat, self._on_heartbeat)
        self.conn.subscribe(self.source.marker, self._on_state)
        self.conn.subscribe_read_done(self._on_read_done)
        # the rest (the position source's VISION_* reports too) is built after the cycle
        self.conn.set_eager(self.source.eager_classes)
        self._warm_up()
        self.notifier.ready(f"{s.mode} on {s.link.url}")
        self._set_realtime(s.loop.realtime_priority)
        self.gc.start()
        wd_period = Notifier.watchdog_interval_s()
        last_wd = time.monotonic()
        period = 1.0 / s.loop.rate_hz
        deadline = time.monotonic() + period
        t_end = None if s.loop.duration_s is None else time.monotonic() + s.loop.duration_s
        asked_rate = False
        try:
            while not stop.is_set():
                if s.loop.trigger == "state":
                    self._cycle_here = True
                    fallback = time.monotonic() + s.loop.state_timeout_s
                    outcome = await self._wait_state(fallback)
                    if outcome == "pending":
                        self._one_cycle(None, arrival=True)
                    elif outcome == "timeout":
                        self._one_cycle(fallback)     # no sample in time: the fallback cycle
                else:
                    delay = deadline - time.monotonic()
                    if delay > 0:
                        await asyncio.sleep(delay)
                    self._one_cycle(deadline)
                    deadline += period
                    if time.monotonic() - deadline > 0.5:   # far behind: re-anchor, count it
                        deadline = time.monotonic() + period
                if not asked_rate and self.conn.autopilot is not None:
                    asked_rate = True
                    if s.supervisor.param_check != "off" and \
                            self.conn.autopilot.flavour == s.supervisor.autopilot:
                        self._param_task = asyncio.create_task(self._check_params())
                    self._request_rates(time.monotonic())
                elif asked_rate:
                    self._rerequest_rates(time.monotonic())
                now = time.monotonic()
                if wd_period is not None and self.healthy and now - last_wd > wd_period:
                    self.notifier.watchdog()
                    self.notifier.status(f"{self.cycle.state.value}, db {len(self.ctrl.db)}")
                    last_wd = now
                    self.healthy = False
                if self.cycle.finished and s.loop.exit_when_done:
                    break
                if self.cycle.sup.terminal and s.loop.exit_when_done:
                    self._event(self._t_ap, "exit", "stopped for supervisor."
                                f"stopped_terminal_s: exiting ({self.cycle.sup.stop_reason})",
                                "warning")
                    break
                if t_end is not None and now > t_end:
                    break
                await asyncio.sleep(0)
        finally:
            self._cycle_here = False
            self.gc.stop()
            await self._shutdown()
        return 0

    async def _shutdown(self) -> None:
        """Neutral setpoint, hand the vehicle back, save the experience, close everything."""
        self.notifier.stopping()
        if self.quiet is not None:
            self.quiet.open()          # the helpers flush freely from now on
        if self._param_task is not None:
            self._param_task.cancel()
        conn = self.conn
        if conn is not None and self.cycle.state in _HAND_BACK_AT_SHUTDOWN:
            await self._hand_back_at_shutdown(conn)
        self.worker.close()
        failures = self.store.save_failures
        self.store.save_now(self.ctrl.db.snapshot())
        if self.store.save_failures > failures:
            self._event(self._t_ap, "database_save_failed", f"could not save the "
                        f"{len(self.ctrl.db)} experience entries: {self.store.last_error}",
                        "error", {"failures": self.store.save_failures})
        else:
            self._event(self._t_ap, "shutdown", f"saved {len(self.ctrl.db)} experience "
                        f"entries to {self.store.path}")
        summary = self.summary()
        if self.summary_path:
            Path(self.summary_path).write_text(json.dumps(summary, indent=1))
        if self.flog is not None:
            self.flog.write("events", schema.event_message(self._t_ap, kind="summary",
                                                           message="daemon statistics",
                                                           data=summary))
            self.flog.close()
        if self.pub is not None:
            self.pub.close()
        if conn is not None:
            await conn.close()
        self.notifier.close()

    def _request_rates(self, now: float) -> None:
        """SET_MESSAGE_INTERVAL for the state stream (not waited for: the loop runs on)."""
        self._rates_asked_s = now
        self.rate_requests += 1
        for msg_id, rate_hz in self.source.message_intervals():
            self.conn.send_command_long(*codec.cmd_set_message_interval(msg_id, rate_hz))

    def _rerequest_rates(self, now: float) -> None:
        """No state sample for ``_RATE_RETRY_S`` with the autopilot there (the request was
        lost, or the autopilot rebooted and forgot the rates): ask again, every
        ``_RATE_RETRY_S`` while the stream is missing."""
        if now - self._rates_asked_s < _RATE_RETRY_S:
            return
        hb = self.conn.latest(codec.Heartbeat)
        if hb is None or now - hb.t_rx_s > _RATE_RETRY_S:
            return                                  # no autopilot to ask
        slot = self.source.latest(self.conn)
        if slot is None or now - slot.t_rx_s > _RATE_RETRY_S:
            self._request_rates(now)

    async def _hand_back_at_shutdown(self, conn) -> None:
        """Stopping while we command: the hand-back command (``handback_mode``; LAND in
        LANDING), resent every ``_SHUTDOWN_RETRY_S`` until acknowledged, for at most
        ``_SHUTDOWN_HANDBACK_S``, with the hover (on the ground: neutral) setpoint streamed
        meanwhile so that the autopilot does not fall into its offboard-loss failsafe first.
        Nothing is sent when the autopilot is no longer in our offboard mode (a pilot or the
        autopilot has it: a mode command would override them)."""
        state = self.cycle.state
        hb = conn.autopilot
        if hb is not None and not hb.in_offboard:
            self._event(self._t_ap, "shutdown", f"stopping in {state.name}: the autopilot is "
                        f"in {hb.mode_name}, not ours: nothing handed back", "warning")
            return
        airborne = state in (State.TAKEOFF, State.MISSION, State.HOLD, State.HANDBACK,
                             State.LANDING)
        q, thr = self.cycle.hover_setpoint() if airborne else self.cycle.neutral_setpoint()
        mode = "land" if state is State.LANDING else self.s.supervisor.handback_mode
        pair = self._command_pair(Command.LAND if mode == "land" else Command.HOLD)
        tries = max(1, round(_SHUTDOWN_HANDBACK_S / _SHUTDOWN_RETRY_S))
        task = asyncio.ensure_future(conn.command_pair(pair, timeout_s=_SHUTDOWN_RETRY_S,
                                                       retries=tries - 1))
        t_end = time.monotonic() + _SHUTDOWN_HANDBACK_S + 0.1
        taken = False
        while not task.done() and time.monotonic() < t_end:
            conn.send_attitude_target(q, thr, type_mask=7)
            hb = conn.autopilot
            if hb is not None and not hb.in_offboard:
                taken = True          # the autopilot switched: handed back
                break
            await asyncio.wait([task], timeout=0.05)
        ack = task.result() if task.done() else None
        if not task.done():
            task.cancel()
        if ack is not None and ack.result in (0, 5):
            how, sev = "acknowledged", "warning"
        elif taken:
            how, sev = f"the autopilot switched to {conn.autopilot.mode_name}", "warning"
        elif ack is not None:
            how, sev = f"REFUSED (MAV_RESULT {ack.result})", "critical"
        else:
            how, sev = (f"NOT acknowledged within {_SHUTDOWN_HANDBACK_S:g} s: the autopilot's "
                        "offboard-loss failsafe applies"), "critical"
        self._event(self._t_ap, "shutdown", f"stopping in {state.name}: vehicle handed back "
                    f"({mode}): {how}", sev)

    def summary(self) -> dict:
        st = self.ctrl.stats
        return {"db_size": len(self.ctrl.db), "hits": st["hits"], "misses": st["misses"],
                "added": st["added"], "derived": st["derived"],
                "compiled_hits": st["compiled_hits"],
                "cycle_us": self.cycle_us.summary(), "query_us": self.query_us.summary(),
                "state_to_setpoint_us": self.state_to_setpoint_us.summary(),
                "state_to_setpoint_parts_us": {k: r.summary() for k, r in
                                               self.parts_us.items()},
                "arrival_to_setpoint_us": self.arrival_to_setpoint_us.summary(),
                "arrival_wake_us": self.arrival_wake_us.summary(),
                "lateness_ms": self.late_ms.summary(), "deadline_misses": self.deadline_misses,
                "fallback_cycles": self.fallback_cycles, "stale_skipped": self.stale_skipped,
                "rate_requests": self.rate_requests,
                "gc": {"paced_passes": self.gc.cycles, "collected": self.gc.collected,
                       "max_pass_ms": [round(v, 3) for v in self.gc.max_pass_ms]},
                "quiet_window": ({"helper_waits": self.quiet.waits,
                                  "helper_timeouts": self.quiet.timeouts}
                                 if self.quiet is not None else None),
                "tracking_error_max_m": round(self.cycle.tracking_error_max_m, 4),
                "model_error_ratio_max": [round(v, 3) for v in
                                          self.cycle.model_error.max_ratio.tolist()],
                "state": self.cycle.state.value, "stop_reason": self.cycle.sup.stop_reason,
                "param_check": self.cycle.sup.param_check.value,
                "commands_sent": dict(self._cmds_sent),
                "worker": {"solved": self.worker.solved, "dropped": self.worker.dropped,
                           "failed": self.worker.failed, "waits": self.worker.waits,
                           "timeouts": self.worker.timeouts},
                "link": self.conn.counters.as_dict() if self.conn is not None else {},
                "telemetry": self.pub.status() if self.pub is not None else {},
                "flight_log": self.flog.status() if self.flog is not None else None,
                "cpu_s": time.process_time()}


_NONE = frozenset()


def _frozen(pending: set) -> frozenset:
    """The acknowledgements gathered since the last cycle, handed over (``pending`` empty
    after); mostly none, then no new object."""
    if not pending:
        return _NONE
    out = frozenset(pending)
    pending.clear()
    return out


def _release(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


def run_daemon(settings: Settings, summary_path: str | None = None) -> int:
    """Run until SIGTERM/SIGINT, the end of the flight, or ``loop.duration_s``."""
    pin_blas_threads()
    # A background thread (telemetry encoding, flight log, solver worker) holding the GIL when
    # a state sample arrives hands it over after at most this long (CPython's default is
    # 5 ms, longer than the whole latency budget).
    sys.setswitchinterval(0.0002)
    app = CompanionApp(settings, summary_path=summary_path)

    async def main():
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        return await app.run(stop)

    return asyncio.run(main())

