"""The runs of one rig: start, stop, e-stop, reference and status, without any transport.

:class:`RunManager` is what ``heli serve`` does with a command once Zenoh has delivered it.
Everything it talks to is injected (the taps of a run, the operator's liveliness, the plant,
the config, the log), so it runs the simulator in a test without a network. One run at a time;
its lock guards the state only and is never held across I/O: a start reserves the slot under
the lock, opens the plant and looks for its operator outside it, then publishes the run.

A run's loop runs either on a thread of this process (``processes=None``: the plant opened
here, every tap here) or, in ``heli serve``, in a process of its own
(:mod:`~heli_service.service.run_process`, which opens the plant and records), so that no
command's work shares a GIL with it; the manager's calls are the same either way.
"""

from __future__ import annotations

import hmac
import json
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

from drivers.base import Driver
from heli_service import config as config_mod
from heli_service.config import Config
from heli_service.core.reference import ReferenceChange
from heli_service.errors import ConfigError, HeliError
from heli_service.record.contract import PARTIAL_SUFFIX
from heli_service.run.loop import RunControl, Tap, discard_taps, run_experiment
from heli_service.run.plant import open_plant
from heli_service.run.prepare import PreparedRun, prepare_run
from heli_service.run.realtime import bound_heap, fifo_priority, trim_heap
from heli_service.run.result import Event, RunInfo, RunSummary, run_stopped
from heli_service.run.safety import TIGHTEN_ONLY_KEYS, check_reference, tighten_only
from heli_service.schema import EventKind, PlantKind, Status, Variant
from heli_service.service.protocol import (
    LEASE_S,
    STOP_ANSWER_S,
    LastRun,
    LeaseRenewed,
    LeaseRequest,
    ReferenceRequest,
    ReferenceSet,
    RequestError,
    RunStatus,
    ServiceState,
    Started,
    StartRequest,
    StatusReply,
    Stopped,
)
from heli_service.service.run_process import (
    ProcessControl,
    RunFailed,
    RunProcess,
    RunProcesses,
    SampleTap,
)

#: What a remote start's ``overrides`` may set on any plant (a key, or every key under a
#: ``prefix.``): the controller's gains, adaptation, network and funnel (research; each
#: validated like the config file) and how metrics are taken (when they start, the settling
#: band). ``controller.u_max`` and the
#: limits of :data:`~heli_service.run.safety.TIGHTEN_ONLY_KEYS` may only be tightened.
REMOTE_KEYS: tuple[str, ...] = ("controller.", "run.settle_s", "run.settling_band_rad")
#: ... and on the simulator only: the simulated plant (on hardware the plant is the rig).
REMOTE_SIM_KEYS: tuple[str, ...] = (
    "plant.params.",
    "plant.scale.",
    "plant.realism.",
    "plant.substeps",
)


def _matches(key: str, allowed: tuple[str, ...]) -> bool:
    return any(key == k or (k.endswith(".") and key.startswith(k)) for k in allowed)


_DEFAULTS = Config().model_dump()
#: keys that are unset (None: derived) by default, and a value of the kind they take
_UNSET_LIKE: dict[str, Any] = {
    "controller.u_max": (0.0, 0.0),
    "controller.classic.rho_inf": 0.0,
    "controller.classic.decay": 0.0,
}


def _like(key: str) -> Any:
    """The default value at dotted ``key`` (its type is what an override must have)."""
    if key.startswith("plant.limits."):
        return (0.0, 0.0)
    if key in _UNSET_LIKE:
        return _UNSET_LIKE[key]
    value: Any = _DEFAULTS
    for part in key.split("."):
        if not isinstance(value, dict) or part not in value:
            return None  # not a config key: the config's validation names it
        value = value[part]
    return value


def _same_kind(value: Any, like: Any) -> bool:
    if isinstance(like, bool):
        return isinstance(value, bool)
    if isinstance(like, int | float):
        return isinstance(value, int | float) and not isinstance(value, bool)
    if isinstance(like, tuple | list):
        return isinstance(value, list) and all(_same_kind(v, like[0]) for v in value)
    return True  # strings, enums, nested sections: the config's validation checks them


def remote_overrides(overrides: Mapping[str, Any], plant: PlantKind) -> dict[str, Any]:
    """A remote start's ``overrides``, flattened to dotted keys, or a RequestError naming the
    first key a remote start may not set (or whose value is of the wrong type)."""
    flat = config_mod.dotted_keys(overrides)
    for key, value in flat.items():
        shown = config_mod.clipped(key, 80)
        if _matches(key, REMOTE_SIM_KEYS) and plant.hardware:
            raise RequestError(f"override '{shown}' is for the simulator only, not {plant}")
        if not (
            key in TIGHTEN_ONLY_KEYS or _matches(key, REMOTE_KEYS) or _matches(key, REMOTE_SIM_KEYS)
        ):
            raise RequestError(
                f"override '{shown}' may not be set by a remote start (it may set "
                f"{', '.join(k + '*' if k.endswith('.') else k for k in REMOTE_KEYS)}, "
                f"on sim {', '.join(k + '*' if k.endswith('.') else k for k in REMOTE_SIM_KEYS)}"
                f", and tighten {', '.join(TIGHTEN_ONLY_KEYS)}; the rest is the service's config)"
            )
        like = _like(key)
        if like is not None and not _same_kind(value, like):
            got = json.dumps(value)
            got = config_mod.clipped(got, 40)
            raise RequestError(f"override '{shown}': {got} is not of the key's type")
    return flat


class OperatorWatch(Protocol):
    """A watch on an operator's liveliness token, released when its run ends."""

    def undeclare(self) -> None: ...


#: ``(operator, control) → watch``: e-stops ``control`` when the operator's token goes;
#: raises RequestError when the operator is not attached.
WatchFactory = Callable[[str, RunControl], OperatorWatch]


class Lease:
    """An attached run's lease: e-stops ``control`` unless renewed with ``secret`` at least
    every ``lease_s`` [s] (from its making on). Only the client that started the run knows the
    secret (it went in the start's body, to the service alone), so nobody else can hold the
    run alive by declaring its operator's token."""

    def __init__(self, secret: str, control: RunControl, lease_s: float = LEASE_S) -> None:
        self._secret = secret.encode()
        self._control = control
        self._lease_s = lease_s
        self._renewed = threading.Event()
        self._over = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="heli-lease", daemon=True)
        self._thread.start()

    def renew(self, secret: str) -> bool:
        """Renew it if ``secret`` is the run's; whether it was."""
        if not hmac.compare_digest(secret.encode(), self._secret):
            return False
        self._renewed.set()
        return True

    def _watch(self) -> None:
        while not self._over.is_set():
            if not self._renewed.wait(self._lease_s):
                if not self._over.is_set():
                    self._control.estop(
                        f"operator lease expired (not renewed for {self._lease_s:g} s: the"
                        " operator's client is gone or cut off)"
                    )
                return
            self._renewed.clear()

    def close(self) -> None:
        """The run ended: the lease no longer matters."""
        self._over.set()
        self._renewed.set()


class _Attached:
    """An attached run's watches: its operator's token (through the transport) and its lease."""

    def __init__(self, token: OperatorWatch, lease: Lease) -> None:
        self.token, self.lease = token, lease

    def undeclare(self) -> None:
        self.lease.close()
        self.token.undeclare()


#: ``(recording path, config) → taps`` of one run (the recorder and the telemetry).
TapsFactory = Callable[[Path, Config], Sequence[Tap]]

#: how long a shutdown waits for the run to end (a stop: 0 V, the recording closed, ≲ 5 s) [s]
SHUTDOWN_S = 10.0
#: ... and for the run's thread once its process has been killed instead [s]
KILLED_RUN_S = 3.0
#: how long ``stop`` waits for the loop to be over: a run still starting (its recorder process
#: coming up, ≲ 2 s) starts, sees the stop and ends at its first sample [s]
LOOP_STOP_S = 30.0


@dataclass
class CurrentRun:
    """The run that holds the rig's slot, from its reservation to its end."""

    info: RunInfo
    control: RunControl
    recording: Path
    operator: str | None  #: None: the run belongs to the service
    launched: bool = False  #: its plant is open and its thread started
    lease: Lease | None = None  #: an attached run's lease, once its operator was seen
    ended: threading.Event = field(default_factory=threading.Event)

    @property
    def run_id(self) -> str:
        return self.info.run_id

    def end(self) -> None:
        """The slot is free: the loop is over (if it ever began), the run has ended."""
        self.control.loop_over.set()
        self.ended.set()

    def wait_stopped(self, loop_s: float = LOOP_STOP_S, answer_s: float = STOP_ANSWER_S) -> None:
        """Wait (at most ``loop_s``) for the loop to be over (0 V written; a run still starting
        first finishes starting), then at most ``answer_s`` for the taps to close."""
        if self.control.loop_over.wait(loop_s):
            self.ended.wait(answer_s)

    @property
    def config(self) -> Config:
        return self.info.config


@dataclass
class RigState:
    """What the manager's lock guards."""

    current: CurrentRun | None = None
    last: LastRun | None = None
    closing: bool = False


#: a status reuses loop statistics this recent [s]: computing them (two percentiles over the
#: last 8192 samples) holds the GIL ~0.6 ms, and a burst of status queries must not cost that
#: each (benchmarks/bench_bodies.py)
STATUS_STATS_AGE_S = 0.25
#: ... and is done where that much fits in the loop's sleep before its next deadline [s]: the
#: command thread's slot (server.COMMAND_WORK_S, 0.4 ms) is too short for it, and a status
#: burst made every fourth of them run across a sample (its compute stretched to 0.3-0.8 ms)
STATUS_STATS_WORK_S = 0.8e-3


def allowed_law(variant: Variant | str, allowed: Sequence[Variant | str]) -> None:
    """ConfigError unless ``variant`` is one of the service's ``[service] laws``."""
    if variant not in allowed:
        names = ", ".join(str(law) for law in allowed)
        raise ConfigError(
            f"law {str(variant)!r} is not allowed on this service ([service] laws = [{names}]);"
            " ask its operator, or start one of those"
        )


def base_overrides(request: StartRequest) -> dict[str, Any]:
    """The service's own config for the request's plant: what its limits are checked against."""
    return {"plant.kind": request.plant}


def start_overrides(request: StartRequest) -> dict[str, Any]:
    """The config overrides a start request stands for (a service run is always real time);
    RequestError for an override a remote start may not set (:func:`remote_overrides`).
    A voltage limit set for one axis leaves the other at the plant's own
    (:meth:`~heli_service.config.PlantConfig.voltage_limits`)."""
    overrides = remote_overrides(request.overrides, request.plant)
    overrides.update(
        {
            "run.variant": str(request.variant),
            "run.duration_s": request.duration_s,
            "run.realtime": True,
            **base_overrides(request),
        }
    )
    if request.x0 is not None:
        overrides["run.x0"] = list(request.x0)
    if request.seed is not None:
        overrides["run.seed"] = request.seed
    if request.label is not None:
        overrides["recording.label"] = request.label
    if request.reference is not None:
        overrides["reference"] = request.reference.model_dump()
    return overrides


class _InThread:
    """A run whose loop runs on a thread of this process, on a plant opened here."""

    def __init__(self, driver: Driver, taps: Sequence[Tap]) -> None:
        self.driver = driver
        self.taps = taps

    def run(
        self, run: CurrentRun, warnings: Sequence[tuple[EventKind, str]], log: Callable[[str], None]
    ) -> RunSummary:
        result = run_experiment(
            run.config,
            driver=self.driver,
            taps=self.taps,
            control=run.control,
            info=run.info,
            notice=log,
            warnings=warnings,
        )
        return result.summary()  # not its sample table (23 MB for 120 s)

    def close(self) -> None:
        self.driver.close()


class _InProcess:
    """A run in a process of its own (:mod:`.run_process`), which owns its plant and
    recording; ``taps`` get its samples and events here."""

    def __init__(self, process: RunProcess, taps: Sequence[SampleTap]) -> None:
        self.process = process
        self.taps = taps

    def run(
        self, run: CurrentRun, warnings: Sequence[tuple[EventKind, str]], log: Callable[[str], None]
    ) -> RunSummary:
        self.process.go()  # launched: every check of the start has passed
        return self.process.follow(run.control, self.taps, run.info, log)

    def close(self) -> None:
        self.process.close()


def _refused(exc: HeliError) -> RequestError:
    return exc if isinstance(exc, RequestError) else RequestError(str(exc))


def _ignore(*_args: object) -> None:
    pass


class RunManager:
    """The runs of rig ``rig``; every method answers with a reply or raises RequestError."""

    def __init__(
        self,
        rig: str,
        *,
        recordings: Path,
        load_config: Callable[[dict[str, Any]], Config],
        taps: TapsFactory,
        watch_operator: WatchFactory | None = None,
        plant: Callable[[Config], Driver] = open_plant,
        processes: RunProcesses | None = None,
        loop_stats: Callable[[], Mapping[str, float | int]] = dict,
        publish: Callable[[str, Event], None] = _ignore,
        log: Callable[[str], None] = _ignore,
        prepare: Callable[[Config, Path], PreparedRun] = lambda cfg, folder: prepare_run(
            cfg, folder=folder
        ),
    ) -> None:
        self.rig = rig
        self.recordings = recordings
        self._load_config = load_config
        self._taps = taps
        self._watch_operator = watch_operator
        self._open_plant = plant
        #: runs in processes of their own (``heli serve``); None: on a thread of this one,
        #: with ``plant`` and every tap here
        self._processes = processes
        self._loop_stats = loop_stats  #: the telemetry's lateness and put cost of the run
        self._publish = publish  #: an event no tap could tell (a run that raised)
        self._log = log  #: one line per run transition
        #: a start's checks, identity, recording (under ``folder``) and warnings
        #: (:func:`~heli_service.run.prepare.prepare_run`, with the service's config file)
        self._prepare = prepare
        self._lock = threading.Lock()
        self._state = RigState()
        self._threads: list[threading.Thread] = []
        self._stats: tuple[float, str, dict[str, float | int]] = (-math.inf, "", {})
        bound_heap()  # a long-lived process: run after run must not grow it (bench_memory.py)
        if processes is None:
            from heli_service.compiled import compiled_closed_loop, compiled_law_step_at

            # the law's kernels load (or compile) once with the manager, not at each start
            compiled_law_step_at()
            compiled_closed_loop()

    # -- start --------------------------------------------------------------------------------
    def start(self, request: StartRequest) -> Started:
        """Check the request, reserve the rig, open the plant, and start the run's thread.

        The run's limits are the service's own (its config for this plant) or tighter ones
        the request asked for (:func:`~heli_service.run.safety.tighten_only`).
        """
        with self._lock:  # before loading configs (ms of the GIL) for a start that cannot be
            self._check_free()
        try:
            base = self._load_config(base_overrides(request))
            allowed_law(request.variant, base.service.laws)
            cfg = self._load_config(start_overrides(request))
            tighten_only(base, cfg)
            prepared = self._prepare(cfg, self.recordings)
        except HeliError as exc:
            raise _refused(exc) from None
        run = self._reserve(prepared, request.operator)
        try:  # the recording's folder is checked before the plant is touched
            taps = self._taps(run.recording, cfg)
        except HeliError as exc:
            self._release(run)
            raise _refused(exc) from None
        warnings = prepared.warnings
        try:  # I/O, outside the lock: a serial handshake takes up to 2 s
            body = self._open(run, taps, warnings)
        except HeliError as exc:
            discard_taps(taps)
            self._release(run)
            raise _refused(exc) from None
        except BaseException:
            discard_taps(taps)
            self._release(run)
            raise
        watch: OperatorWatch | None = None
        try:
            watch = self._watch(request, run)  # up to a second
            self._launch(run, body, watch, warnings)
        except BaseException:
            if watch is not None:
                watch.undeclare()
            body.close()
            discard_taps(taps)
            self._release(run)
            raise
        return Started(run.run_id, str(run.recording), cfg.run.duration_s)

    def _open(
        self, run: CurrentRun, taps: Sequence[Tap], warnings: Sequence[tuple[EventKind, str]]
    ) -> _InThread | _InProcess:
        """Open the run's plant: here, or in the run's process (with its recording)."""
        if self._processes is None:
            return _InThread(self._open_plant(run.config), taps)
        process = self._processes.take()
        process.open(run.info, run.recording, warnings)
        assert isinstance(run.control, ProcessControl)
        run.control.attach(process)
        return _InProcess(process, cast(Sequence[SampleTap], taps))  # telemetry: on_sample

    def _reserve(self, prepared: PreparedRun, operator: str | None) -> CurrentRun:
        with self._lock:
            self._check_free()
            state = self._state
            control = RunControl() if self._processes is None else ProcessControl()
            run = CurrentRun(prepared.info, control, prepared.recording, operator)
            state.current = run
        return run

    def _check_free(self) -> None:
        """RequestError unless the rig's slot is free for a start (the lock is held)."""
        state = self._state
        if state.current is not None:
            raise RequestError(f"a run is in progress ({state.current.run_id}); stop it first")
        if state.closing:
            raise RequestError("the service is shutting down")

    def _release(self, run: CurrentRun) -> None:
        """Give the slot back after a start that failed."""
        with self._lock:
            if self._state.current is run:
                self._state.current = None
        run.end()
        self._refill()  # the start may have used the spare

    def _watch(self, request: StartRequest, run: CurrentRun) -> OperatorWatch | None:
        """An attached start's watches: its operator's token must be there, and its lease
        starts (:class:`Lease`); None for a run that belongs to the service."""
        if request.operator is None or request.operator_secret is None:
            return None
        if self._watch_operator is None:
            raise RequestError("this service cannot watch operators; start without 'operator'")
        token = self._watch_operator(request.operator, run.control)
        run.lease = Lease(request.operator_secret, run.control)
        return _Attached(token, run.lease)

    def renew(self, request: LeaseRequest) -> LeaseRenewed:
        """Renew the attached run's lease; RequestError if there is none, or the secret is not
        the one it was started with."""
        with self._lock:
            run = self._current()
        if run.lease is None:
            raise RequestError(f"the run in progress ({run.run_id}) has no lease to renew")
        if not run.lease.renew(request.secret):
            raise RequestError(f"that is not the lease of the run in progress ({run.run_id})")
        return LeaseRenewed(run.run_id)

    def _launch(
        self,
        run: CurrentRun,
        body: _InThread | _InProcess,
        watch: OperatorWatch | None,
        warnings: Sequence[tuple[EventKind, str]],
    ) -> None:
        thread = threading.Thread(
            target=self._run, args=(run, body, watch, warnings), name="heli-run", daemon=True
        )
        with self._lock:
            if self._state.closing:
                raise RequestError("the service is shutting down")
            run.launched = True
            self._threads = [t for t in self._threads if t.is_alive()] + [thread]
        thread.start()

    # -- the run's thread ---------------------------------------------------------------------
    def _run(
        self,
        run: CurrentRun,
        body: _InThread | _InProcess,
        watch: OperatorWatch | None,
        warnings: Sequence[tuple[EventKind, str]],
    ) -> None:
        cfg, info = run.config, run.info
        self._log(
            f"run {info.run_id} started: {info.variant} on {info.plant_kind}, "
            f"{cfg.run.duration_s:g} s at {cfg.run.rate_hz:g} Hz"
            + (f", attached to {run.operator}" if run.operator is not None else "")
        )
        began = time.monotonic()
        for _, line in warnings:
            self._log(f"run {info.run_id}: warning: {line}")
        try:
            summary = body.run(run, warnings, lambda line: self._log(f"run {info.run_id}: {line}"))
            last = LastRun.of(summary, self._loop_stats())
        except Exception as exc:  # reported in status; the service goes on
            error = str(exc) if isinstance(exc, RunFailed) else f"{type(exc).__name__}: {exc}"
            last = self._failed(run, error, time.monotonic() - began)
        finally:
            body.close()
            if watch is not None:
                watch.undeclare()
        trim_heap()  # the run's memory back to the OS, before the slot is free for the next
        with self._lock:
            self._state.last = last
            self._state.current = None
        self._log(ended_line(last))
        run.end()
        self._refill()  # the next run's process loads while none is asked for

    def _refill(self) -> None:
        """A spare process for the next run, unless the service is shutting down."""
        if self._processes is not None and not self._state.closing:
            self._processes.refill()

    def _failed(self, run: CurrentRun, error: str, wall_s: float) -> LastRun:
        """The last run of a loop that raised, or of a run's process that died: the samples it
        took, and what its recorder kept (``heli report --partial``); monitors hear of it
        from here."""
        samples, time_s = run.control.samples_done, run.control.time_s
        partial = run.recording.with_name(run.recording.name + PARTIAL_SUFFIX)
        kept = str(partial) if partial.exists() else None
        last = LastRun(
            run_id=run.run_id,
            status=Status.FAILED,
            reason=error,
            samples=samples,
            wall_s=wall_s,
            recording=kept,
            loop=dict(self._loop_stats()),
        )
        self._publish(
            run.run_id, run_stopped(run.run_id, samples, time_s, Status.FAILED, error, 0, 0)
        )
        return last

    # -- commands during a run ----------------------------------------------------------------
    def _current(self) -> CurrentRun:
        """The run holding the slot (the lock is held); RequestError if there is none."""
        run = self._state.current
        if run is None:
            raise RequestError("no run in progress")
        return run

    def stop(self, *, estop: bool = False) -> Stopped:
        """Stop (or e-stop) the run and answer once it has ended."""
        with self._lock:
            run = self._current()
            if estop:
                run.control.estop("e-stop command")
            else:
                run.control.stop("stop command")
        run.wait_stopped()  # outside the lock: the run's thread takes it to finish
        with self._lock:
            last = self._state.last
        return Stopped(run.run_id, last if last and last.run_id == run.run_id else None, estop)

    def estop(self) -> Stopped:
        """E-stop the run (0 V from the next sample) and answer once it has ended."""
        return self.stop(estop=True)

    def reference(self, ref: ReferenceRequest) -> ReferenceSet:
        """Switch the run to ``ref``, checked against the running run's limits."""
        with self._lock:
            run = self._current()
        try:  # a start may have narrowed the envelope: its config, not the base one
            check_reference(ref, run.config)
        except HeliError as exc:
            raise _refused(exc) from None
        run.control.set_reference(ReferenceChange(ref.build(), ref.blend_s))
        return ReferenceSet(ref)

    @contextmanager
    def command_slot(self, work_s: float) -> Iterator[None]:
        """Where a command thread does ``work_s`` [s] of work on the GIL while a loop runs.

        It starts once the work fits before the loop's next deadline
        (:meth:`RunControl.wait_between_samples`), and runs at SCHED_FIFO one below the
        loop's priority where that is granted: a thread holding the GIL the loop waits for
        must not be preempted by the machine's other work (Zenoh's threads, the recorder, a
        sender on the same cores), or the loop waits with it. At once and unchanged when no
        loop runs (a start's work then makes the run's thread and recorder at normal priority).
        """
        with self._lock:
            run = self._state.current
        if run is None or not run.launched or run.control.schedule is None:
            yield  # no loop paced in this process (a run in its own shares no GIL with it)
            return
        run.control.wait_between_samples(work_s)
        with fifo_priority(run.config.run.realtime_priority - 1):
            yield

    def status(self) -> StatusReply:
        """The rig's state, its run if any, and how the last run ended."""
        with self._lock:
            run, last = self._state.current, self._state.last
        if run is None:
            return StatusReply(self.rig, ServiceState.IDLE, last)
        control = run.control
        if control.loop_over.is_set():
            state = ServiceState.STOPPING
        elif run.launched and control.samples_done > 0:
            state = ServiceState.RUNNING
        else:
            state = ServiceState.STARTING
        return StatusReply(
            self.rig,
            state,
            last,
            RunStatus(
                run.run_id,
                control.time_s,
                control.samples_done,
                run.config.run.duration_s,
                str(run.recording),
                run.operator,
                self._recent_loop_stats(run.run_id, control) if run.launched else {},
            ),
        )

    def _recent_loop_stats(self, run_id: str, control: RunControl) -> dict[str, float | int]:
        """The run's loop statistics, computed at most every STATUS_STATS_AGE_S (none yet:
        computed again, it is cheap and the first samples are coming), between two samples."""
        at, of, stats = self._stats
        now = time.monotonic()
        if of != run_id or now - at >= STATUS_STATS_AGE_S or not stats.get("samples"):
            control.wait_between_samples(STATUS_STATS_WORK_S)
            stats = dict(self._loop_stats())
            self._stats = (now, run_id, stats)
        return dict(stats)

    # -- life cycle ---------------------------------------------------------------------------
    def close(self, reason: str = "service shutting down") -> None:
        """Refuse new starts and stop the run (its recording closed whole); see :meth:`join`."""
        with self._lock:
            self._state.closing = True
            if self._state.current is not None:
                self._state.current.control.stop(reason)

    def join(self, timeout_s: float = SHUTDOWN_S) -> bool:
        """Wait (at most ``timeout_s``) until no run is in progress; True if none is.

        A run's process that has not ended its run by then is killed (on hardware the
        device's watchdog zeroes the outputs), and its thread given a last few seconds.
        """
        deadline = time.monotonic() + timeout_s
        with self._lock:
            run = self._state.current
            threads = list(self._threads)
        if run is not None and not run.ended.wait(timeout_s):
            kill = getattr(run.control, "kill", None)
            if kill is not None:
                kill()
            deadline = time.monotonic() + KILLED_RUN_S
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()))
        if self._processes is not None:
            self._processes.close()
        return not any(thread.is_alive() for thread in threads)


def ended_line(last: LastRun) -> str:
    """The log line of a run's end: status, reason, samples, misses and recording."""
    return (
        f"run {last.run_id} {last.status}"
        + (f" ({last.reason})" if last.reason else "")
        + f": {last.samples} samples, {last.deadline_misses} deadline misses"
        + (f", recording {last.recording}" if last.recording else ", no recording")
    )
