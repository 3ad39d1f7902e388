"""The sample loop: driver → controller → driver at a fixed rate, with taps for recording.

Data flows one way. Each sample: read the driver, check safety, compute the control, write the
driver, store one row of :data:`heli_service.schema.NAMES`. Taps (recording, telemetry) get
blocks of finished rows and the events; they must not block. Every exit path (end of run,
safety trip, stop, e-stop, driver fault, Ctrl-C, any other exception: `failed`) writes 0 V
and closes every tap.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, NoReturn, Protocol

import numpy as np

from drivers.base import Driver
from drivers.sim import SimPlant
from heli_service.config import Config
from heli_service.core.controller import FunnelEvent
from heli_service.core.model import AXES
from heli_service.core.reference import Blend, ReferenceChange, RefSample
from heli_service.errors import DriverError, Infeasible, SafetyTrip
from heli_service.run import offline
from heli_service.run.law import Controller
from heli_service.run.plant import open_plant
from heli_service.run.realtime import Pacer, frozen_heap, realtime_thread
from heli_service.run.result import (
    Event,
    RunInfo,
    RunResult,
    metrics_of,
    new_run_info,
    run_stopped,
)
from heli_service.run.safety import Supervisor, blend_length, check_start
from heli_service.schema import COLUMN, WIDTH, EventKind, Status, Variant, sample_row

REALTIME_SWITCH_INTERVAL_S = 100e-6
#: a sample's work after its deadline (wake-up lateness + compute, p99 on a 2-vCPU VM) [s]
SAMPLE_MARGIN_S = 200e-6


class Tap(Protocol):
    """A consumer of the loop's output; must return quickly (hand work to its own thread).

    A tap may also define ``on_sample(row: tuple)``, called on the control thread with every
    finished row (telemetry); it must cost microseconds. ``on_block`` may return an event the
    tap has to tell as it happens (a recorder that died); the loop logs it to every tap. A
    tap that holds something before its run starts (a recorder's waiting process) defines
    ``discard()``, called when the run will not start after all.
    """

    def on_start(self, run: RunInfo) -> None: ...
    def on_block(self, rows: np.ndarray) -> Event | None: ...
    def on_event(self, event: Event) -> None: ...
    def close(self, result: RunResult) -> None: ...


class RunControl:
    """Thread-safe requests to a running loop: stop (graceful) and e-stop (0 V at once)."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._estop = threading.Event()
        self._lock = threading.Lock()
        self._reference = None
        #: set once the loop has taken its last sample and written 0 V (taps may still close)
        self.loop_over = threading.Event()
        #: a real-time loop's deadlines, ``start + k·period`` (perf_counter s, s), else None
        self.schedule: tuple[float, float] | None = None
        self.reason = ""
        self.samples_done = 0  #: written by the loop each sample (for status reports)
        self.time_s = 0.0  #: the last sample's time [s]

    def stop(self, reason: str = "stop requested") -> None:
        self.reason = reason
        self._stop.set()

    def estop(self, reason: str = "e-stop") -> None:
        self.reason = reason
        self._estop.set()
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    @property
    def estopped(self) -> bool:
        return self._estop.is_set()

    def wait_between_samples(self, work_s: float, timeout_s: float = 0.05) -> None:
        """Block (another thread) until the loop has finished a sample and ``work_s`` [s] of
        work would end before its next deadline; at once when the loop is not real-time.

        A command thread calls this before work that holds the GIL (parsing a body, replying),
        so that the work falls in the loop's sleep and not across its compute. Reads only what
        the loop writes anyway: no cost per sample. Gives up after ``timeout_s`` (a loop that
        runs behind has no such moment).
        """
        schedule = self.schedule
        if schedule is None:
            return
        start, period = schedule
        perf = time.perf_counter
        give_up = perf() + timeout_s
        while not self.loop_over.is_set():
            now = perf()
            next_deadline = start + self.samples_done * period
            if next_deadline - now >= work_s or now >= give_up:
                return
            # the loop is in a sample, or about to take one: try again once it is done
            time.sleep(max(next_deadline - now, 0.0) + SAMPLE_MARGIN_S)

    def set_reference(self, reference) -> None:
        """Switch the reference from the next sample on."""
        with self._lock:
            self._reference = reference

    def take_reference(self):
        """The pending reference, if any (the loop calls this; cheap when there is none)."""
        if self._reference is None:
            return None
        with self._lock:
            reference, self._reference = self._reference, None
        return reference


class EventLog:
    """The run's event log: each event is kept and handed to every tap as it happens."""

    def __init__(self, taps: Sequence[Tap]) -> None:
        self.events: list[Event] = []
        self._taps = taps

    def emit(self, step: int, time_s: float, kind: EventKind, message: str, **data: Any) -> None:
        """Log an event made of these fields."""
        self.add(Event(step, time_s, kind, message, data))

    def add(self, event: Event) -> None:
        """Log ``event``: keep it and hand it to every tap."""
        self.events.append(event)
        for tap in self._taps:
            tap.on_event(event)


class SaturationWatch:
    """An event when U(v) departs from v on an axis: at most one per axis per ``quiet_s``."""

    def __init__(self, events: EventLog, quiet_s: float = 1.0) -> None:
        self._events = events
        self._quiet_s = quiet_s
        self._saturated = {axis: False for axis in AXES}
        self._quiet_until = {axis: 0.0 for axis in AXES}

    def check(
        self, step: int, time_s: float, v_pitch: float, u_pitch: float, v_yaw: float, u_yaw: float
    ) -> None:
        """Take one sample's commanded ``v`` and applied ``u`` [V] per axis at ``time_s`` [s]."""
        saturated = self._saturated
        if v_pitch != u_pitch or saturated["pitch"]:  # cheap when nothing saturates
            self.axis(step, time_s, "pitch", v_pitch, u_pitch)
        if v_yaw != u_yaw or saturated["yaw"]:
            self.axis(step, time_s, "yaw", v_yaw, u_yaw)

    @property
    def saturated(self) -> dict[str, bool]:
        """Whether U departed from v on each axis at the last sample checked."""
        return self._saturated

    def axis(self, step: int, time_s: float, axis: str, v: float, u: float) -> None:
        saturated = v != u
        if saturated and not self._saturated[axis] and time_s >= self._quiet_until[axis]:
            self._events.emit(
                step,
                time_s,
                EventKind.SATURATION,
                f"{axis} saturated (v={v:+.1f} V, U={u:+.1f} V)",
                axis=axis,
                v=v,
                u=u,
            )
            self._quiet_until[axis] = time_s + self._quiet_s
        self._saturated[axis] = saturated


class SoftStart:
    """The plant's voltage limits scaled by a fraction in [0, 1] (``safety.soft_start_s``):
    what a sample may apply while they ramp up from 0."""

    def __init__(self, limits) -> None:
        self.limits = limits

    def clamp(self, v_pitch: float, v_yaw: float, fraction: float) -> tuple[float, float]:
        """``v_pitch``, ``v_yaw`` [V] within ``fraction`` × the limits."""
        lim = self.limits
        return (
            min(max(v_pitch, lim.pitch_min * fraction), lim.pitch_max * fraction),
            min(max(v_yaw, lim.yaw_min * fraction), lim.yaw_max * fraction),
        )

    def upper(self, fraction: float) -> tuple[float, float]:
        """The upper limits in force (pitch, yaw) [V] at ``fraction`` of the ramp."""
        return self.limits.pitch_max * fraction, self.limits.yaw_max * fraction

    def describe(self, soft_start_s: float) -> str:
        lim = self.limits
        return (
            f"soft start: the voltage limits ramp from 0 to pitch [{lim.pitch_min:g},"
            f" {lim.pitch_max:g}] V and yaw [{lim.yaw_min:g}, {lim.yaw_max:g}] V over"
            f" {soft_start_s:g} s (safety.soft_start_s): the limit in force at t is t /"
            f" {soft_start_s:g} s of these"
        )


class BlockFeeder:
    """Hands finished rows to the taps in blocks, so that no tap works per sample.

    In real time every ``block`` rows (live viewers); as fast as possible (``block`` 0) once
    per ``every_s`` of wall time and at the end, because sending while the loop runs makes
    the recorder's threads slow the loop down (measured: ~20 → ~40 µs per sample at times).
    """

    def __init__(
        self,
        taps: Sequence[Tap],
        events: EventLog,
        rows: np.ndarray,
        block: int,
        every_s: float = 1.0,
    ) -> None:
        self._taps = taps
        self._events = events
        self._rows = rows
        self._block = block
        self._every_s = every_s
        self._next = time.perf_counter() + every_s
        self.sent = 0

    def after(self, done: int) -> None:
        """Called after each sample with the number of rows done."""
        if self._block:
            if done - self.sent >= self._block:
                self.flush(done)
        elif done % 1000 == 0 and time.perf_counter() >= self._next:
            self.flush(done)
            self._next = time.perf_counter() + self._every_s

    def flush(self, done: int) -> None:
        """Hand every row not yet sent."""
        if done > self.sent:
            block = self._rows[self.sent : done]
            for tap in self._taps:
                told = tap.on_block(block)
                if told is not None:
                    self._events.add(told)
            self.sent = done


def block_samples(cfg: Config) -> int:
    """Rows per block for the taps: the config's, else 1/5 s in real time, else 0 (by time)."""
    if cfg.recording.block_samples:
        return cfg.recording.block_samples
    return max(1, round(cfg.run.rate_hz / 5)) if cfg.realtime else 0


@contextmanager
def _paced(cfg: Config, events: EventLog, notice: Callable[[str], None] | None) -> Iterator[Pacer]:
    """The loop's pacing: real-time thread settings for the run (restored after), and a Pacer."""
    switch_interval = sys.getswitchinterval()
    with ExitStack() as stack:
        if cfg.realtime:
            # A tap thread holding the GIL delays the loop by up to the switch interval (5 ms
            # by default); 100 µs bounds that stall at a fraction of a period.
            sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
            stack.callback(sys.setswitchinterval, switch_interval)
            stack.enter_context(frozen_heap())
            note = stack.enter_context(realtime_thread(cfg.run.realtime_priority))
            if note:
                events.emit(0, 0.0, EventKind.REALTIME, note)
                if notice is not None:
                    notice(note)
        yield Pacer(1.0 / cfg.run.rate_hz, cfg.run.spin_s)


class _Run:
    """One run in progress: the parts each sample goes through, and how the run ended."""

    def __init__(self, cfg: Config, driver: Driver, taps: Sequence[Tap], control: RunControl):
        self.cfg = cfg
        self.driver = driver
        self.taps = taps
        self.control = control
        self.total = round(cfg.run.duration_s * cfg.run.rate_hz)
        self.rows = np.empty((self.total, WIDTH))
        self.log = EventLog(taps)
        self.saturation = SaturationWatch(self.log)
        self.feeder = BlockFeeder(taps, self.log, self.rows, block_samples(cfg))
        self.supervisor = Supervisor(cfg)
        self.status, self.reason = Status.COMPLETED, ""
        self.done = 0
        self.misses = 0
        self.wall_start = time.perf_counter()
        self._last_funnel: list[FunnelEvent] = []  #: the funnel events of the last sample with any

    def last_time_s(self) -> float:
        """The time of the last sample taken [s] (0 before the first)."""
        return float(self.rows[self.done - 1, COLUMN["time_s"]]) if self.done else 0.0

    def samples(self, pacer: Pacer, progress: Callable[[int, int], None] | None) -> None:
        """Take every sample until the end, a stop or an e-stop (exceptions end it too)."""
        cfg, driver, control, rows = self.cfg, self.driver, self.control, self.rows
        sample_taps = [tap.on_sample for tap in self.taps if hasattr(tap, "on_sample")]
        if offline.runs_in_kernel(cfg, driver, bool(sample_taps)):
            self._kernel_samples(pacer, progress)
            return
        controller = Controller(cfg.controller_params(), pacer.period_s)
        reference = cfg.reference.build()
        reference_code = reference.encoded()
        # the first sample's feasibility check evaluates it: its kernel loads now (~3 ms in
        # a fresh process), not within the first deadline (4-7 misses at every start)
        reference.at(0.0)
        check_measurement = self.supervisor.check_measurement
        saturation, feeder = self.saturation.check, self.feeder.after
        realtime, period, total = cfg.realtime, pacer.period_s, self.total
        # One clock per loop (DESIGN §12): a driver whose read blocks until its hardware's next
        # sample is the pacer, and how late a sample is comes from the driver (how long it had
        # waited when read, by the card's clock); the host's pacer runs only for the others.
        card_paced = realtime and getattr(driver, "paced_by_hardware", False)
        host_paced = realtime and not card_paced
        stale_seen = 0
        progress_every = max(1, min(500, total // 100 or 1))
        perf = time.perf_counter
        blend: Blend | None = None  #: a change of reference under way (bumpless)
        soft_start_s = cfg.soft_start_s
        soft_start = SoftStart(driver.limits)
        full_limit = soft_start.upper(1.0)  # once: every sample after the ramp records it
        if soft_start_s > 0.0:
            self._soft_start_said(soft_start, soft_start_s)
        pacer.restart()  # the set-up above (a few ms in a fresh process) is not sample 0's
        self.wall_start = prev_start = pacer.start
        if host_paced:
            control.schedule = (pacer.start, period)
        t0: float | None = None
        for k in range(total):
            lateness = pacer.wait(k) if host_paced else 0.0
            estop = False
            if control.stopping:
                estop = self._stop_requested()
                if not estop:
                    break
            start = perf()
            m = driver.read()
            if card_paced:
                start = perf()  # the wait for the card's sample is not this sample's work
                lateness = driver.sample_age_s  # type: ignore[attr-defined]
                # the next deadline is the card's next sample: where command work may go
                control.schedule = (start - lateness - k * period, period)
                stale = driver.stale_samples  # type: ignore[attr-defined]
                if stale != stale_seen:  # samples the loop fell behind and read past: missed
                    self._missed(stale - stale_seen, m.time_s - (m.time_s if t0 is None else t0))
                    stale_seen = stale
            if t0 is None:
                t0 = m.time_s
                self._check_feasible(controller, m.pitch, m.yaw, reference.at(0.0))
            t = m.time_s - t0
            check_measurement(m.pitch, m.yaw, m.pitch_rate, m.yaw_rate)
            if blend is None:
                out, ref = controller.step_at(
                    t, m.pitch, m.yaw, m.pitch_rate, m.yaw_rate, reference_code
                )
            else:  # a change under way: the blend in Python, then new's kernel again
                ref = blend.at(t)
                out = controller.step(t, m.pitch, m.yaw, m.pitch_rate, m.yaw_rate, ref)
                if blend.over(t):
                    blend = None
            if out.events:
                self._funnel_events(k, out.events)
            abort = out.abort  # this sample reached the funnel: stored at 0 V, then the stop
            if not abort and not (math.isfinite(out.v_pitch) and math.isfinite(out.v_yaw)):
                raise SafetyTrip("controller output is not finite (NaN or inf)")
            # the limits ramp from 0 over the soft start: a fraction t / soft_start_s
            fraction = t / soft_start_s if t < soft_start_s else 1.0
            if estop or abort:
                u = driver.write(0.0, 0.0)
            elif fraction < 1.0:
                u = driver.write(*soft_start.clamp(out.u_pitch, out.u_yaw, fraction))
            else:
                u = driver.write(out.u_pitch, out.u_yaw)
            end = perf()
            limit = full_limit if fraction == 1.0 else soft_start.upper(fraction)
            # offline the sample period is the loop's Ts (wall time between samples is only the
            # previous one's compute, which compute_s holds)
            since = start - prev_start if realtime else period
            own = controller.own_signals()
            row = sample_row(k, t, m, ref, out, u, limit, since, end - start, lateness, own)
            rows[k] = row
            for publish in sample_taps:
                publish(row)
            prev_start = start
            self.done = done = k + 1
            control.samples_done, control.time_s = done, t
            if estop:
                self._estopped(k, t)
                break
            if abort:
                self._abort(k, t, out.events)
            if realtime and lateness + (end - start) > period:
                self.misses += 1
                self.supervisor.deadline_missed(t)
            saturation(k, t, out.v_pitch, u[0], out.v_yaw, u[1])
            feeder(done)
            if progress is not None and done % progress_every == 0:
                progress(done, total)
            # after the write, in the sample's slack: encoding a new reference and telling
            # its event (~50 µs for a 64-move one) must not delay this sample's voltages
            change = control.take_reference()
            if change is not None:
                blend = self._blend_to(change, blend or reference, done, t)
                reference, reference_code = blend.new, blend.new.encoded()

    def _soft_start_said(self, soft_start: SoftStart, soft_start_s: float) -> None:
        """The run's event that its voltage limits ramp up from 0 over ``soft_start_s``."""
        lim = self.driver.limits
        self.log.emit(
            0,
            0.0,
            EventKind.SOFT_START,
            soft_start.describe(soft_start_s),
            soft_start_s=soft_start_s,
            limits_v=[lim.pitch_min, lim.pitch_max, lim.yaw_min, lim.yaw_max],
        )

    def _missed(self, count: int, t: float) -> None:
        """``count`` samples the card took while the loop was behind: each a deadline missed."""
        for _ in range(count):
            self.misses += 1
            self.supervisor.deadline_missed(t)

    def _blend_to(self, change: Any, old: Any, done: int, t: float) -> Blend:
        """A reference change asked for at ``t``: the bumpless blend from ``old`` (the reference,
        or a blend still under way) into the new one, told as an event."""
        new, shortest_s = _change(change, self.cfg)
        blend = Blend(old, new, t, blend_length(old, new, shortest_s, self.cfg))
        self.log.emit(done, t, EventKind.REFERENCE, f"reference changed to {blend}")
        return blend

    def _kernel_samples(self, pacer: Pacer, progress: Callable[[int, int], None] | None) -> None:
        """The offline sim run in blocks of the compiled closed loop (:mod:`.offline`): the
        rows, events and endings of :meth:`samples`, a block at a time; a stop (or e-stop)
        is taken between blocks."""
        from heli_service.core.kernels import layout

        cfg, control, rows, total = self.cfg, self.control, self.rows, self.total
        driver = self.driver
        assert isinstance(driver, SimPlant)
        reference = cfg.reference.build()
        m = driver.read()
        controller = Controller(cfg.controller_params(), pacer.period_s)
        self._check_feasible(controller, m.pitch, m.yaw, reference.at(0.0))
        loop = offline.KernelLoop(cfg, driver, reference.encoded())  # compiles, once
        block = block_samples(cfg) or offline.BLOCK_SAMPLES
        period_col, compute_col = COLUMN["period_s"], COLUMN["compute_s"]
        watch = self.saturation
        progress_every = max(1, min(500, total // 100 or 1))
        perf = time.perf_counter
        self.wall_start = perf()  # the loop's time, not the compile's (once, before)
        k = 0
        while k < total:
            if control.stopping:
                if self._stop_requested():  # offline there is no 0 V sample to log
                    self._estopped(max(k - 1, 0), self.last_time_s())
                break
            change = control.take_reference()
            if change is not None:  # offline: switched at once (no blend in the kernel)
                reference = _change(change, cfg)[0]
                loop.reference = reference.encoded()
                self.log.emit(
                    k, control.time_s, EventKind.REFERENCE, f"reference changed to {reference}"
                )
            view = rows[k : min(k + block, total)]
            started = perf()
            done, funnel, status = loop.block(k, view)
            view[:done, compute_col] = (perf() - started) / max(done, 1)  # the block's mean
            view[:done, period_col] = pacer.period_s  # offline: the loop's period, not a wall time
            view[:done, COLUMN["lateness_s"]] = 0.0
            offline.replay_events(
                view[:done],
                funnel,
                watch.axis,
                watch.saturated,
                self._funnel_events,
                k,
                pacer.period_s,
                aborted=status == layout.LOOP_ABORT,
            )
            k += done
            self.done = k
            control.samples_done, control.time_s = k, self.last_time_s()
            if status == layout.LOOP_ABORT:
                last = k - 1
                self._abort(last, float(rows[last, COLUMN["time_s"]]), self._last_funnel)
            if status == layout.LOOP_MEASUREMENT:
                self.supervisor.check_measurement(*driver.state)  # raises: the same message
                raise SafetyTrip("measurement left the envelope")  # (unreachable: checked)
            if status == layout.LOOP_NOT_FINITE:
                raise SafetyTrip("controller output is not finite (NaN or inf)")
            self.feeder.after(k)
            if progress is not None and (k % progress_every == 0 or k == total):
                progress(k, total)

    def _check_feasible(
        self, controller: Controller, pitch: float, yaw: float, ref: RefSample
    ) -> None:
        """Infeasible if the law cannot start from the first measurement (before any voltage)."""
        refusal = start_refusal(controller, pitch, yaw, ref)
        if refusal is not None:
            raise Infeasible(refusal)

    def _stop_requested(self) -> bool:
        """A stop was asked: True for an e-stop (this sample is still logged, at 0 V)."""
        if self.control.estopped:
            return True
        self.status, self.reason = Status.STOPPED, self.control.reason
        return False

    def _estopped(self, step: int, time_s: float) -> None:
        self.status, self.reason = Status.ESTOPPED, self.control.reason
        self.log.emit(step, time_s, EventKind.ESTOP, f"e-stop: {self.control.reason}; 0 V applied")

    def _abort(self, step: int, time_s: float, events: Sequence[FunnelEvent]) -> NoReturn:
        """The funnel policy is abort and sample ``step`` (stored, at 0 V) reached the funnel:
        the SafetyTrip that ends the run, saying where."""
        classic = self.cfg.run.variant is Variant.CLASSIC_PPC
        key = "controller.classic.funnel_policy" if classic else "controller.funnel_policy"
        closeness = "e/ρ" if classic else "Ψ"
        where = " and ".join(
            f"{ev.axis} ({closeness} = {ev.psi:+.4f}, e = {ev.error_rad:+.3f} rad)"
            for ev in events
            if ev.action == "abort"
        )
        raise SafetyTrip(
            f"{where or 'the error'} reached the funnel at {time_s:.3f} s ({key} = abort)"
        )

    def _funnel_events(self, step: int, events: Sequence[FunnelEvent]) -> None:
        """Log funnel events of sample ``step`` (kept as the last: an abort names them)."""
        self._last_funnel = list(events)
        classic = self.cfg.run.variant is Variant.CLASSIC_PPC
        closeness = "e/ρ" if classic else "Ψ"
        for ev in events:
            self.log.emit(
                step,
                ev.time_s,
                EventKind.FUNNEL,
                f"{ev.axis} reached the funnel ({closeness}={ev.psi:+.4f}, "
                f"e={ev.error_rad:+.3f} rad): {ev.action}",
                axis=ev.axis,
                psi=ev.psi,
                error_rad=ev.error_rad,
                action=ev.action,
            )

    def ended(self, status: Status, reason: str, fault: str = "", **data: Any) -> None:
        """The run ended by an exception: its status, and a fault event when there is one."""
        self.status, self.reason = status, reason
        if fault:
            self.log.emit(
                self.done, self.last_time_s(), EventKind.FAULT, fault, cause=str(status), **data
            )

    def teardown_failed(self, line: str) -> None:
        """Writing 0 V or releasing the plant failed at the end (``line`` says what, and what
        zeroed the outputs instead): a run that had ended well is a driver fault."""
        if self.status in (Status.COMPLETED, Status.STOPPED, Status.INTERRUPTED):
            self.status, self.reason = Status.FAULT, line
        else:
            self.reason = f"{self.reason}; then {line}"
        self.log.emit(
            self.done, self.last_time_s(), EventKind.FAULT, f"driver fault at the end: {line}"
        )

    def finish(self, info: RunInfo) -> RunResult:
        """Hand the last rows, log the end, compute the metrics and close every tap."""
        wall_s = time.perf_counter() - self.wall_start
        self.feeder.flush(self.done)
        samples = self.rows[: self.done]
        end_t = self.last_time_s()
        driver_stats = self.driver.stats() if hasattr(self.driver, "stats") else {}
        if driver_stats:
            summary = ", ".join(f"{k}={_short(v)}" for k, v in driver_stats.items())
            self.log.emit(
                self.done,
                end_t,
                EventKind.DRIVER,
                f"{self.driver.kind} link: {summary}",
                **driver_stats,
            )
        self.log.add(
            run_stopped(
                info.run_id, self.done, end_t, self.status, self.reason, self.done, self.misses
            )
        )
        events = self.log.events
        result = RunResult(
            info,
            samples,
            events,
            self.status,
            self.reason,
            wall_s,
            self.misses,
            metrics_of(samples, events, self.cfg),
            driver_stats=driver_stats,
        )
        for tap in self.taps:
            tap.close(result)
        return result


def _change(change: Any, cfg: Config) -> tuple[Any, float]:
    """(reference, shortest blend [s]) of a change asked for (a ReferenceChange, or a bare
    reference: the run's ``reference.blend_s``)."""
    if isinstance(change, ReferenceChange):
        return change.reference, change.blend_s
    return change, cfg.reference.blend_s


def _where(exc: BaseException) -> str:
    """``file:line in function`` of the frame that raised ``exc`` (for the fault event)."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return ""
    last = frames[-1]
    return f"{Path(last.filename).name}:{last.lineno} in {last.name}"


def _short(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def teardown(driver: Driver, close: bool, how: str = "") -> str:
    """0 V, then (``close``: the loop opened the driver) release it; each step tried whatever
    failed before. ``how``: how the run ended (its status: the driver's ``end(how)``, which
    the serial DAQ tells its device); "" (an e-stop) is the driver's ``safe()``. Returns what
    failed, as one line ("" when nothing did)."""
    errors: list[str] = []
    try:
        try:
            if how:
                driver.end(how)
            else:
                driver.safe()
        except Exception as exc:  # a DriverError, or a bug: the close below must still run
            errors.append(str(exc) or type(exc).__name__)
    finally:
        if close:
            try:
                driver.close()
            except Exception as exc:
                errors.append(str(exc) or type(exc).__name__)
    return "; then ".join(dict.fromkeys(errors))  # close repeats a failed safe()'s line


def discard_taps(taps: Sequence[Tap]) -> None:
    """Let go of the taps of a run that will not start (see :class:`Tap`'s ``discard``)."""
    for tap in taps:
        discard = getattr(tap, "discard", None)
        if discard is not None:
            discard()


def run_experiment(
    cfg: Config,
    *,
    driver: Driver | None = None,
    taps: Sequence[Tap] = (),
    control: RunControl | None = None,
    progress: Callable[[int, int], None] | None = None,
    info: RunInfo | None = None,
    notice: Callable[[str], None] | None = None,
    warnings: Sequence[tuple[EventKind, str]] = (),
) -> RunResult:
    """Run one experiment to its end (or until stopped) and return its result.

    Parameters
    ----------
    cfg:
        The validated configuration.
    driver:
        The plant; by default the one ``cfg.plant`` describes (opened and closed here).
    taps:
        Consumers of sample blocks and events (recording, telemetry).
    control:
        Stop / e-stop / reference requests from other threads (signals, service commands).
    progress:
        Called as ``progress(done, total)`` every few hundred samples.
    info:
        The run's identity, if the caller made it already (to name the recording).
    notice:
        Called with one line for what the user should know before the run goes on (a real-
        time priority that was refused); the line is also an event of the run.
    warnings:
        (kind, line) events the run starts with, which the caller has already told the user
        (a quanser run without a passed rig check: ``EventKind.RIG_CHECK``).
    """
    owns_driver = driver is None
    try:
        check_start(cfg)
        if cfg.realtime:
            # the law's kernel loads (or compiles) now, before the plant is opened and paced:
            # at the first sample it would make the first deadlines late
            from heli_service.compiled import compiled_law_step_at

            compiled_law_step_at(cfg.controller_params().plugin)
        driver = driver or open_plant(cfg)
    except BaseException:
        discard_taps(taps)
        raise
    control = control or RunControl()
    info = info or new_run_info(cfg, driver.kind)
    try:
        for tap in taps:
            tap.on_start(info)
    except BaseException:  # e.g. the recording cannot start: release the plant untouched
        discard_taps(taps)
        if owns_driver:
            driver.close()
        raise
    run = _Run(cfg, driver, taps, control)
    run.log.emit(
        0,
        0.0,
        EventKind.RUN_STARTED,
        f"run {info.run_id} started ({info.variant}, {info.plant_kind})",
        variant=str(info.variant),
        plant=str(info.plant_kind),
        duration_s=cfg.run.duration_s,
        rate_hz=cfg.run.rate_hz,
    )
    for kind, line in warnings:
        run.log.emit(0, 0.0, kind, line)
    try:
        with _paced(cfg, run.log, notice) as pacer:
            run.samples(pacer, progress)
    except Infeasible as exc:  # an outcome, not a fault: nothing was applied
        run.ended(Status.INFEASIBLE, str(exc))
    except SafetyTrip as trip:
        run.ended(Status.TRIPPED, str(trip), f"safety stop: {trip}")
    except DriverError as exc:
        run.ended(Status.FAULT, str(exc), f"driver fault: {exc}")
    except KeyboardInterrupt:
        run.ended(Status.INTERRUPTED, "interrupted (Ctrl-C)")
    except Exception as exc:  # a bug or impossible numbers: the run failed, and says where
        reason = f"{type(exc).__name__}: {exc}"
        run.ended(Status.FAILED, reason, f"run failed: {reason}", where=_where(exc))
    finally:
        # an e-stop latches the device as an e-stop; every other end says what it was
        how = "" if run.status is Status.ESTOPPED else str(run.status)
        failed = teardown(driver, owns_driver, how)
        control.loop_over.set()
        if failed:
            run.teardown_failed(failed)
        result = run.finish(info)
    if progress is not None:
        progress(run.done, run.total)
    return result


def start_refusal(controller: Controller, pitch: float, yaw: float, ref: RefSample) -> str | None:
    """Why the law cannot start from the first measurement ``pitch``, ``yaw`` [rad] and the
    reference at t = 0 (one line), or None: conventional PPC outside its funnel at t = 0, or
    a plug-in law's own start check. A sweep asks it too, before a scenario's kernel."""
    params = controller.params
    variant = params.variant
    if params.plugin is not None:
        refusal = params.plugin.refusal(params.plugin_params, pitch, yaw, ref.pitch, ref.yaw)
        if refusal is not None:
            return f"{variant} cannot start: {refusal}"
    outside = controller.start_violations(pitch - ref.pitch, yaw - ref.yaw)
    if not outside:
        return None
    rho0 = params.classic_funnel()[0]
    where = " and ".join(f"on {axis} is {error:.3f} rad" for axis, error in outside)
    return (
        f"{variant} cannot start: |e(0)| {where} ≥ rho0 = {rho0:.3f} rad (controller.classic.rho0)"
    )


def simulate(cfg: Config) -> RunResult:
    """Run the scenario ``cfg`` describes on the simulated plant, offline, in the kernel
    (no taps, no recording): its RunResult (samples in the order of SIGNALS, events, status,
    reason, metrics). Real time is switched off; a plant with realism that needs Python runs
    the per-sample loop and gives the same result, slower."""
    if cfg.run.realtime:
        cfg = cfg.model_copy(update={"run": cfg.run.model_copy(update={"realtime": False})})
    return run_experiment(cfg)
