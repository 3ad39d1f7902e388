"""``heli serve``: the long-running Zenoh control service of one rig (DESIGN §5, §7).

One session in peer mode listens on the configured endpoint (loopback by default) and is the
hub that monitors and operators connect to as clients. Commands are queryables under
``heli/<rig>/cmd/``; each request body is JSON, validated, and a bad request gets an error
reply (``reply_err``) with one clear line while the service keeps serving. One experiment
runs at a time, in real time, on its own thread, recorded like ``heli run`` and published
sample by sample.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from heli_service import config as config_mod
from heli_service.config import Config, ReferenceConfig
from heli_service.errors import HeliError
from heli_service.run.loop import RunControl, run_experiment
from heli_service.run.plant import open_plant
from heli_service.run.result import Event, RunResult, json_safe, new_run_info
from heli_service.run.safety import check_reference, check_start
from heli_service.run.schema import EventKind, Status
from heli_service.service.protocol import (
    OPS,
    RequestError,
    StartRequest,
    alive_key,
    cmd_key,
    operator_key,
    parse_body,
    schema,
    schema_key,
)
from heli_service.service.telemetry import Telemetry, open_session, zenoh_config

POLL_S = 0.005  # how often the command thread looks for queries
OPERATOR_LOOKUP_S = 1.0  # how long a start waits to see its operator's liveliness token


class Service:
    """The rig's control service; :meth:`serve` blocks until :meth:`shutdown`."""

    def __init__(
        self,
        base: Config,
        *,
        rig: str,
        listen: str,
        recordings: Path,
        connect: str | None = None,
        zenoh_config_file: Path | None = None,
        config_file: Path | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.base = base
        #: called with one line per run transition (``heli serve`` prints them)
        self.log: Callable[[str], None] = log or (lambda line: None)
        self.config_file = config_file
        self.rig = rig
        self.listen = listen
        self.connect = connect  #: a router to join (several rigs behind one address), or None
        self.recordings = recordings
        self.zenoh_config_file = zenoh_config_file
        self._shutdown = threading.Event()
        self._lock = threading.Lock()
        self._run_thread: threading.Thread | None = None
        self._control: RunControl | None = None
        self._current: dict[str, Any] | None = None
        self._running_config: Config | None = None  #: the config of the run in progress
        self._last: dict[str, Any] | None = None
        self.telemetry: Telemetry | None = None
        self._session: zenoh.Session | None = None
        self.ready = threading.Event()

    # -- life cycle ---------------------------------------------------------------------------
    def shutdown(self, reason: str = "service shutting down") -> None:
        """Stop the run (recording closed whole) and leave :meth:`serve`."""
        with self._lock:
            if self._control is not None:
                self._control.stop(reason)
        self._shutdown.set()

    def serve(self) -> None:
        """Open the session, declare everything, answer commands until shut down."""
        self.recordings.mkdir(parents=True, exist_ok=True)
        conf = zenoh_config(
            mode="peer",
            listen=self.listen,
            connect=self.connect,
            config_file=self.zenoh_config_file,
        )
        session = open_session(conf, f"heli serve on {self.listen}")
        self._session = session
        try:
            self.telemetry = Telemetry(session, self.rig)
            token = session.liveliness().declare_token(alive_key(self.rig))
            # Channels polled every POLL_S, not Python callbacks: a callback queryable made
            # `heli serve` abort at exit now and then ("FATAL: exception not rethrown": Zenoh
            # let go of the callback on its own thread while Python was finalising), and a
            # thread blocked in recv() cannot be woken by undeclare ("Already borrowed").
            commands = session.declare_queryable(
                cmd_key(self.rig, "*"), zenoh.handlers.FifoChannel(64)
            )
            schemas = session.declare_queryable(
                schema_key(self.rig), zenoh.handlers.FifoChannel(16)
            )
            try:
                self.ready.set()
                while not self._shutdown.is_set():
                    busy = False
                    for queryable, handle in ((commands, self._command), (schemas, self._schema)):
                        query = queryable.try_recv()
                        if query is not None:
                            busy = True
                            with query:
                                handle(query)
                    if not busy:
                        self._shutdown.wait(POLL_S)
                self._join_run()
            finally:
                commands.undeclare()
                schemas.undeclare()
                token.undeclare()
                self.telemetry.undeclare()
        finally:
            self._join_run()
            session.close()

    def _join_run(self) -> None:
        thread = self._run_thread
        if thread is not None:
            thread.join()

    # -- queries ------------------------------------------------------------------------------
    def _schema(self, query: zenoh.Query) -> None:
        query.reply(
            schema_key(self.rig), json.dumps(schema()), encoding=zenoh.Encoding.APPLICATION_JSON
        )

    def _command(self, query: zenoh.Query) -> None:
        op = str(query.key_expr).rsplit("/", 1)[-1]
        payload = query.payload.to_bytes() if query.payload is not None else None
        try:
            if op not in OPS:
                raise RequestError(f"unknown command '{op}'; commands: {', '.join(OPS)}")
            reply = getattr(self, f"_cmd_{op}")(payload)
        except HeliError as exc:
            query.reply_err(json.dumps({"error": str(exc)}))
            return
        except Exception as exc:  # a bug must not take the service down
            query.reply_err(json.dumps({"error": f"internal error: {type(exc).__name__}: {exc}"}))
            return
        query.reply(
            str(query.key_expr), json.dumps(reply), encoding=zenoh.Encoding.APPLICATION_JSON
        )

    def _cmd_start(self, payload: bytes | None) -> dict[str, Any]:
        request = parse_body(payload, StartRequest)
        overrides: dict[str, Any] = dict(request.overrides)
        overrides.update(
            {
                "run.global_ppc": request.variant == "ppc",
                "run.duration_s": request.duration_s,
                "run.realtime": True,
                "plant.kind": request.plant,
            }
        )
        if request.x0 is not None:
            overrides["run.x0"] = list(request.x0)
        if request.seed is not None:
            overrides["run.seed"] = request.seed
        if request.reference is not None:
            overrides["reference"] = request.reference.model_dump()
        try:
            cfg = config_mod.load(self.config_file, overrides)
        except HeliError as exc:
            raise RequestError(str(exc)) from None
        check_reference(cfg.reference, cfg)
        with self._lock:
            if self._run_thread is not None and self._run_thread.is_alive():
                running = self._current["run_id"] if self._current else "?"
                raise RequestError(f"a run is in progress ({running}); stop it first")
            if self._shutdown.is_set():
                raise RequestError("the service is shutting down")
            try:
                check_start(cfg)
                driver = open_plant(cfg)
            except HeliError as exc:
                raise RequestError(str(exc)) from None
            control = RunControl()
            try:
                watch = self._watch_operator(request.operator, control)
            except RequestError:
                driver.close()
                raise
            info = new_run_info(cfg, driver.kind)
            path = self.recordings / f"{info.run_id}.rrd"
            self._control = control
            self._running_config = cfg
            self._current = {
                "run_id": info.run_id,
                "duration_s": cfg.run.duration_s,
                "recording": str(path),
                "operator": request.operator,  # None: the run belongs to the service
            }
            self._run_thread = threading.Thread(
                target=self._run,
                args=(cfg, driver, info, control, path, watch),
                name="heli-run",
                daemon=True,
            )
            self._run_thread.start()
        return {"started": info.run_id, "recording": str(path), "duration_s": cfg.run.duration_s}

    def _watch_operator(self, operator: str | None, control: RunControl):
        """E-stop ``control`` when the operator's liveliness token goes; None: not attached.

        One history subscriber both sees the token (its PUT, or the start is refused) and its
        end (DELETE). A subscriber declared without history after the token had arrived
        through a router was not told when the router link dropped (eclipse-zenoh 1.10).
        """
        if operator is None:
            return None
        assert self._session is not None
        key = operator_key(self.rig, operator)
        present = threading.Event()

        def on_change(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                present.set()
            else:
                control.estop(f"operator link lost ({key} is gone)")

        watch = self._session.liveliness().declare_subscriber(key, on_change, history=True)
        if not present.wait(OPERATOR_LOOKUP_S):
            watch.undeclare()
            raise RequestError(
                f"operator {operator!r} is not attached: no liveliness token {key} "
                "(`heli cmd start --attach` declares it)"
            )
        return watch

    def _run(self, cfg: Config, driver, info, control: RunControl, path: Path, watch) -> None:
        from heli_service.record.writer import Recorder

        assert self.telemetry is not None
        self.log(
            f"run {info.run_id} started: {info.variant} on {info.plant_kind}, "
            f"{cfg.run.duration_s:g} s at {cfg.run.rate_hz:g} Hz"
            + (
                f", attached to {self._current['operator']}"
                if watch is not None and self._current
                else ""
            )
        )
        result: RunResult | None = None
        error = ""
        try:
            recorder = Recorder(path, flush_interval_s=cfg.recording.flush_interval_s)
            result = run_experiment(
                cfg,
                driver=driver,
                taps=[recorder, self.telemetry],
                control=control,
                info=info,
                notice=lambda line: self.log(f"run {info.run_id}: {line}"),
            )
        except Exception as exc:  # reported in status; the service goes on
            error = f"{type(exc).__name__}: {exc}"
        finally:
            driver.close()
            if watch is not None:
                watch.undeclare()
        stats = self._loop_stats()
        last = {
            "run_id": info.run_id,
            "status": str(result.status) if result else str(Status.FAILED),
            "reason": (result.reason if result else error) or "",
            "samples": len(result.samples) if result else 0,
            "deadline_misses": result.deadline_misses if result else 0,
            "recording": result.recording_path if result else None,
            "loop": stats,
        }
        if result is None:  # the loop could not say so itself: monitors hear it from here
            self.telemetry.publish_event(
                info.run_id,
                Event(
                    0,
                    0.0,
                    EventKind.RUN_STOPPED,
                    f"run {info.run_id} ended: failed ({error})",
                    {k: last[k] for k in ("status", "reason", "samples", "deadline_misses")},
                ),
            )
        with self._lock:
            self._last = last
            self._control = None
            self._current = None
            self._running_config = None
        self.log(
            f"run {info.run_id} {last['status']}"
            + (f" ({last['reason']})" if last["reason"] else "")
            + f": {last['samples']} samples, {last['deadline_misses']} deadline misses"
            + (f", recording {last['recording']}" if last["recording"] else ", no recording")
        )

    def _loop_stats(self) -> dict[str, Any]:
        assert self.telemetry is not None
        return {**self.telemetry.lateness.summary(), **self.telemetry.put_cost.summary("put")}

    def _running(self) -> RunControl:
        control = self._control
        if control is None:
            raise RequestError("no run in progress")
        return control

    def _cmd_stop(self, payload: bytes | None) -> dict[str, Any]:
        with self._lock:
            control = self._running()
            control.stop("stop command")
            run_id = self._current["run_id"] if self._current else "?"
        self._join_run()
        return {"stopped": run_id, "last_run": self._last}

    def _cmd_estop(self, payload: bytes | None) -> dict[str, Any]:
        with self._lock:
            control = self._running()
            control.estop("e-stop command")
            run_id = self._current["run_id"] if self._current else "?"
        self._join_run()
        return {"estopped": run_id, "last_run": self._last}

    def _cmd_reference(self, payload: bytes | None) -> dict[str, Any]:
        ref = parse_body(payload, ReferenceConfig)
        with self._lock:
            control = self._running()
            # against the running run's limits: a start may have narrowed the envelope
            check_reference(ref, self._running_config or self.base)
            control.set_reference(ref.build())
        return {"reference": ref.model_dump()}

    def _cmd_status(self, payload: bytes | None) -> dict[str, Any]:
        with self._lock:
            control, current, last = self._control, self._current, self._last
        status: dict[str, Any] = {
            "rig": self.rig,
            "state": "idle"
            if control is None
            else "running"
            if control.samples_done
            else "starting",
            "last_run": last,
        }
        if control is not None and current is not None and self.telemetry is not None:
            status.update(
                run_id=current["run_id"],
                elapsed_s=control.time_s,
                samples=control.samples_done,
                duration_s=current["duration_s"],
                recording=current["recording"],
                operator=current["operator"],
                loop=self._loop_stats(),
            )
        return json_safe(status)
