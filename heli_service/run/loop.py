"""The sample loop: driver → controller → driver at a fixed rate, with taps for recording.

Data flows one way. Each sample: read the driver, check safety, compute the control, write the
driver, store one row of :data:`heli_service.run.schema.NAMES`. Taps (recording, telemetry) get
blocks of finished rows and the events; they must not block. Every exit path (end of run,
safety trip, stop, e-stop, driver fault, Ctrl-C) writes 0 V and closes every tap.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from typing import Any, Protocol

import numpy as np

from drivers.base import Driver
from heli_service.config import Config
from heli_service.core.controller import AdaptiveController
from heli_service.core.metrics import run_metrics
from heli_service.errors import DriverError, SafetyTrip
from heli_service.run.plant import open_plant
from heli_service.run.realtime import Pacer, realtime_thread
from heli_service.run.result import Event, RunInfo, RunResult, new_run_info
from heli_service.run.safety import Supervisor, check_start
from heli_service.run.schema import COLUMN, WIDTH

REALTIME_SWITCH_INTERVAL_S = 100e-6


class Tap(Protocol):
    """A consumer of the loop's output; must return quickly (hand work to its own thread).

    A tap may also define ``on_sample(row: tuple)``, called on the control thread with every
    finished row (telemetry); it must cost microseconds.
    """

    def on_start(self, run: RunInfo) -> None: ...
    def on_block(self, rows: np.ndarray) -> None: ...
    def on_event(self, event: Event) -> None: ...
    def close(self, result: RunResult) -> None: ...


class RunControl:
    """Thread-safe requests to a running loop: stop (graceful) and e-stop (0 V at once)."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._estop = threading.Event()
        self._lock = threading.Lock()
        self._reference = None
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


def _short(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def run_experiment(
    cfg: Config,
    *,
    driver: Driver | None = None,
    taps: Sequence[Tap] = (),
    control: RunControl | None = None,
    progress: Callable[[int, int], None] | None = None,
    info: RunInfo | None = None,
    notice: Callable[[str], None] | None = None,
) -> RunResult:
    """Run one experiment to its end (or until stopped) and return its result.

    Parameters
    ----------
    cfg:
        The validated configuration.
    driver:
        The plant; by default the one ``cfg.plant`` describes.
    taps:
        Consumers of sample blocks and events (recording, telemetry).
    control:
        Stop / e-stop requests from other threads (signals, service commands).
    progress:
        Called as ``progress(done, total)`` every few hundred samples.
    notice:
        Called with one line for what the user should know before the run goes on (a real-
        time priority that was refused); the line is also an event of the run.
    """
    check_start(cfg)
    control = control or RunControl()
    owns_driver = driver is None
    driver = driver or open_plant(cfg)
    info = info or new_run_info(cfg, driver.kind)
    period = 1.0 / cfg.run.rate_hz
    total = round(cfg.run.duration_s * cfg.run.rate_hz)
    realtime = cfg.realtime
    # Taps get blocks of rows: in real time every 1/5 s (live viewers); as fast as possible
    # once per second of wall time (or at the end), because sending while the loop runs makes
    # the recorder's threads slow the loop down (measured: ~20 → ~40 µs per sample at times).
    block = cfg.recording.block_samples or (max(1, round(cfg.run.rate_hz / 5)) if realtime else 0)
    hand_every_s = 1.0
    next_hand = time.perf_counter() + hand_every_s
    controller = AdaptiveController(cfg.controller.build(cfg.run.global_ppc, cfg.run.seed), period)
    reference = cfg.reference.build()
    supervisor = Supervisor(cfg)
    rows = np.empty((total, WIDTH))
    events: list[Event] = []
    funnel_counts = [0, 0]
    sat_state = [False, False]
    sat_quiet_until = [0.0, 0.0]
    status, reason = "completed", ""
    misses = 0
    done = 0
    sent = 0

    def emit(step: int, t: float, kind: str, message: str, **data: Any) -> None:
        event = Event(step, t, kind, message, data)
        events.append(event)
        for tap in taps:
            tap.on_event(event)

    try:
        for tap in taps:
            tap.on_start(info)
    except BaseException:  # e.g. the recording cannot start: release the plant untouched
        if owns_driver:
            driver.close()
        raise
    sample_taps = [tap.on_sample for tap in taps if hasattr(tap, "on_sample")]
    emit(
        0,
        0.0,
        "run_started",
        f"run {info.run_id} started ({info.variant}, {info.plant_kind})",
        variant=info.variant,
        plant=info.plant_kind,
        duration_s=cfg.run.duration_s,
        rate_hz=cfg.run.rate_hz,
    )

    perf = time.perf_counter
    switch_interval = sys.getswitchinterval()
    priority = ExitStack()
    if realtime:
        # A tap thread holding the GIL delays the loop by up to the switch interval (5 ms by
        # default); 100 µs bounds that stall at a fraction of a period.
        sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
        note = priority.enter_context(realtime_thread(cfg.run.realtime_priority))
        if note:
            emit(0, 0.0, "realtime", note)
            if notice is not None:
                notice(note)
    pacer = Pacer(period, cfg.run.spin_s)
    wall_start = pacer.start
    prev_start = wall_start
    t0: float | None = None
    progress_every = max(1, min(500, total // 100 or 1))
    try:
        for k in range(total):
            lateness = pacer.wait(k) if realtime else 0.0
            estop = False
            if control.stopping:
                if not control.estopped:
                    status, reason = "stopped", control.reason
                    break
                estop = True  # this sample is still measured and logged, with 0 V applied
            new_reference = control.take_reference()
            if new_reference is not None:
                reference = new_reference
                emit(k, control.time_s, "reference", f"reference changed to {new_reference!r}")
            start = perf()
            m = driver.read()
            if t0 is None:
                t0 = m.time_s
            t = m.time_s - t0
            supervisor.check_measurement(m.pitch, m.yaw, m.pitch_rate, m.yaw_rate)
            ref = reference.at(t)
            out = controller.step(t, m.pitch, m.yaw, m.pitch_rate, m.yaw_rate, ref)
            if out.events:
                for ev in out.events:
                    funnel_counts[0 if ev.axis == "pitch" else 1] += 1
                    emit(
                        k,
                        t,
                        "funnel",
                        f"{ev.axis} reached the funnel (Ψ={ev.psi:+.4f}, e={ev.error_rad:+.3f} rad): "
                        f"{ev.action}",
                        axis=ev.axis,
                        psi=ev.psi,
                        error_rad=ev.error_rad,
                        action=ev.action,
                    )
                if out.abort:
                    raise SafetyTrip("funnel reached with funnel_policy = abort")
            if not (math.isfinite(out.v_pitch) and math.isfinite(out.v_yaw)):
                raise SafetyTrip("controller output is not finite (NaN or inf)")
            if estop:
                u_p, u_y = driver.write(0.0, 0.0)
            else:
                u_p, u_y = driver.write(out.u_pitch, out.u_yaw)
            end = perf()
            row = (
                k,
                t,
                m.pitch,
                m.yaw,
                m.pitch_rate,
                m.yaw_rate,
                ref.pitch,
                ref.yaw,
                out.e_pitch,
                out.e_yaw,
                out.bound_pitch,
                out.bound_yaw,
                out.v_pitch,
                out.v_yaw,
                u_p,
                u_y,
                out.weight_norm,
                out.xi_hat_pitch,
                out.xi_hat_yaw,
                out.psi_pitch,
                out.psi_yaw,
                start - prev_start,
                end - start,
                lateness,
            )
            rows[k] = row
            for publish in sample_taps:
                publish(row)
            prev_start = start
            done = k + 1
            control.samples_done = done
            control.time_s = t
            if estop:
                status, reason = "estopped", control.reason
                emit(k, t, "estop", f"e-stop: {control.reason}; 0 V applied")
                break
            if realtime and lateness + (end - start) > period:
                misses += 1
                supervisor.deadline_missed(t)
            for axis, (v, u) in enumerate(((out.v_pitch, u_p), (out.v_yaw, u_y))):
                saturated = v != u
                if saturated and not sat_state[axis] and t >= sat_quiet_until[axis]:
                    name = "pitch" if axis == 0 else "yaw"
                    emit(
                        k,
                        t,
                        "saturation",
                        f"{name} saturated (v={v:+.1f} V, U={u:+.1f} V)",
                        axis=name,
                    )
                    sat_quiet_until[axis] = t + 1.0  # at most one saturation event per axis per s
                sat_state[axis] = saturated
            if block:
                if done - sent >= block:
                    for tap in taps:
                        tap.on_block(rows[sent:done])
                    sent = done
            elif done % 1000 == 0 and perf() >= next_hand:
                for tap in taps:
                    tap.on_block(rows[sent:done])
                sent = done
                next_hand = perf() + hand_every_s
            if progress is not None and done % progress_every == 0:
                progress(done, total)
    except SafetyTrip as trip:
        status, reason = "tripped", str(trip)
        emit(done, rows[done - 1, 1] if done else 0.0, "fault", f"safety stop: {trip}")
    except DriverError as exc:
        status, reason = "fault", str(exc)
        emit(done, rows[done - 1, 1] if done else 0.0, "fault", f"driver fault: {exc}")
    except KeyboardInterrupt:
        status, reason = "interrupted", "interrupted (Ctrl-C)"
    finally:
        sys.setswitchinterval(switch_interval)
        priority.close()
        try:
            driver.safe()
            if owns_driver:
                driver.close()
        finally:
            wall_s = perf() - wall_start
            samples = rows[:done]
            if done > sent:
                for tap in taps:
                    tap.on_block(rows[sent:done])
            end_t = float(samples[-1, 1]) if done else 0.0
            driver_stats = driver.stats() if hasattr(driver, "stats") else {}
            if driver_stats:
                summary = ", ".join(f"{k}={_short(v)}" for k, v in driver_stats.items())
                emit(done, end_t, "driver", f"{driver.kind} link: {summary}", **driver_stats)
            emit(
                done,
                end_t,
                "run_stopped",
                f"run {info.run_id} ended: {status}" + (f" ({reason})" if reason else ""),
                status=status,
                reason=reason,
                samples=done,
                deadline_misses=misses,
            )
            metrics = run_metrics(
                samples[:, COLUMN["time_s"]],
                samples[:, [COLUMN["e_pitch"], COLUMN["e_yaw"]]],
                samples[:, [COLUMN["bound_pitch"], COLUMN["bound_yaw"]]],
                samples[:, [COLUMN["v_p"], COLUMN["v_y"]]],
                samples[:, [COLUMN["u_p"], COLUMN["u_y"]]],
                (funnel_counts[0], funnel_counts[1]),
                cfg.run.settle_s,
            )
            result = RunResult(
                info,
                samples,
                events,
                status,
                reason,
                wall_s,
                misses,
                metrics,
                driver_stats=driver_stats,
            )
            for tap in taps:
                tap.close(result)
    if progress is not None:
        progress(done, total)
    return result
