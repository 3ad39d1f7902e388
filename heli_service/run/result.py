"""What a run is: its identity, its events and its result (samples, status, metrics).

One result type per run: it knows its signals (:mod:`heli_service.schema`), config,
events and metrics; the CLI, the recording and the service convert it, they do not restate it.
"""

from __future__ import annotations

import json
import math
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np

from heli_service import __version__
from heli_service.config import Config
from heli_service.core.controller import law_design
from heli_service.core.laws import law_of
from heli_service.core.metrics import (
    FUNNEL_METRICS,
    METRIC_UNITS,
    Outcome,
    run_metrics,
    tracking_outcome,
)
from heli_service.core.model import AXES
from heli_service.core.ppc import classic_original_bound, original_bound
from heli_service.schema import COLUMN, EventKind, Status, Variant

Scalar = str | int | float | bool


@dataclass(frozen=True, slots=True)
class Event:
    """Something worth a line in the log; ``data`` holds its fields (see :class:`EventKind`)."""

    step: int
    time_s: float  #: the run's clock [s]
    kind: EventKind
    message: str  #: for people; programs read ``kind`` and ``data``
    data: Mapping[str, Scalar] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Plain data: ``{step, time_s, kind, message, data}``."""
        return {**asdict(self), "kind": str(self.kind), "data": dict(self.data)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Event:
        """The inverse of :meth:`to_json` (ValueError for an unknown kind)."""
        return cls(
            int(data["step"]),
            float(data["time_s"]),
            EventKind(data["kind"]),
            str(data["message"]),
            dict(data.get("data") or {}),
        )


@dataclass(frozen=True, slots=True)
class RunInfo:
    """Identity of a run, known before its first sample."""

    run_id: str
    started_utc: datetime
    variant: Variant | str  #: the law's name (a plug-in's is a str)
    plant_kind: str  #: a :class:`~heli_service.schema.PlantKind` value
    config: Config
    version: str = __version__

    @property
    def period_s(self) -> float:
        """The sample period [s]."""
        return 1.0 / self.config.run.rate_hz

    @property
    def recording_name(self) -> str:
        """The recording's default file name: ``<run id>.rrd``, or ``<run id>-<label>.rrd``."""
        label = self.config.recording.label
        return f"{self.run_id}-{label}.rrd" if label else f"{self.run_id}.rrd"

    def to_json(self) -> dict[str, Any]:
        """Identity and provenance as plain data (the full config as its JSON text)."""
        return {
            "run_id": self.run_id,
            "variant": str(self.variant),
            "plant_kind": self.plant_kind,
            "version": self.version,
            "seed": self.config.run.seed,
            "rate_hz": self.config.run.rate_hz,
            "started_utc": self.started_utc.isoformat(),
            "config_json": self.config.model_dump_json(),
            # what the law's start designed from the config (LQR-I's K: python-control)
            "law_json": json.dumps(law_design(self.config.controller_params())),
        }


#: A ``reason`` the recordings of earlier versions wrote for "none" (read back as "").
_NO_REASON = "-"


@dataclass(frozen=True, slots=True)
class RunSummary:
    """How a run ended: the one typed shape of a run's result that the loop returns, the
    recording stores (:meth:`to_properties`) and reads back (:meth:`from_properties`), the
    service replies with and the CLI prints (:meth:`to_json`, :meth:`from_json`).

    ``status`` None: the run's end was not seen (a monitor's recording cut short).
    ``metrics`` per axis (units: :data:`~heli_service.core.metrics.METRIC_UNITS`); empty where
    they were not kept (a monitor's recording, the service's status reply after a failure).
    ``received``/``expected``: the samples a monitor received of those the run said it took.
    """

    run_id: str
    status: Status | None
    reason: str = ""  #: "" when the status says it all
    samples: int = 0
    deadline_misses: int = 0
    wall_s: float = 0.0  #: the run's wall time [s]
    recording: str | None = None
    metrics: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    received: int | None = None
    expected: int | None = None

    @property
    def outcome(self) -> Outcome | None:
        """What the run achieved (:func:`run_outcome`); None without metrics to judge by."""
        if not self.metrics and self.status not in LOST_STATUSES:
            return None
        return run_outcome(self.metrics, self.status)

    def ended(self) -> str:
        """In a few words: ``completed``, ``failed: <reason>``, ``did not end (…)``."""
        if self.status is None:
            return "did not end (unfinished recording)"
        return f"{self.status}: {self.reason}" if self.reason else str(self.status)

    def to_json(self) -> dict[str, Any]:
        """Plain, JSON-safe data (∞ and NaN become null), with the metrics' units."""
        data: dict[str, Any] = {
            "run_id": self.run_id,
            "status": None if self.status is None else str(self.status),
            "reason": self.reason,
            "samples": self.samples,
            "deadline_misses": self.deadline_misses,
            "wall_s": self.wall_s,
            "recording": self.recording,
            "outcome": None if self.outcome is None else str(self.outcome),
            "metrics": {axis: dict(values) for axis, values in self.metrics.items()},
            "units": METRIC_UNITS,
        }
        if self.received is not None:
            data.update(received=self.received, expected=self.expected)
        return json_safe(data)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunSummary:
        """The inverse of :meth:`to_json` (a null metric is NaN again; ValueError for a
        status that is not one)."""
        status = data.get("status")
        metrics = data.get("metrics") or {}
        return cls(
            run_id=str(data.get("run_id", "")),
            status=None if status is None else Status(str(status)),
            reason="" if data.get("reason") in (None, _NO_REASON) else str(data["reason"]),
            samples=int(data.get("samples") or 0),
            deadline_misses=int(data.get("deadline_misses") or 0),
            wall_s=float(data.get("wall_s") or 0.0),
            recording=None if data.get("recording") is None else str(data["recording"]),
            metrics={
                axis: {k: math.nan if v is None else float(v) for k, v in values.items()}
                for axis, values in metrics.items()
            },
            received=None if data.get("received") is None else int(data["received"]),
            expected=None if data.get("expected") is None else int(data["expected"]),
        )

    def to_properties(self) -> dict[str, Scalar]:
        """The recording's ``result`` properties: flat scalars (a Rerun property holds no
        nesting, so the metrics are one JSON text; an empty reason is left out)."""
        data = self.to_json()
        props: dict[str, Scalar] = {
            key: data[key]
            for key in ("run_id", "status", "reason", "samples", "deadline_misses", "wall_s")
            if data[key] not in (None, "")
        }
        props["metrics_json"] = json.dumps(data["metrics"])
        if self.received is not None:
            props.update(received=self.received, expected=int(self.expected or 0))
        return props

    @classmethod
    def from_properties(cls, props: Mapping[str, Any], run_id: str = "") -> RunSummary | None:
        """The inverse of :meth:`to_properties`; None for a recording with no ``result``
        (the run's end never came)."""
        if not props:
            return None
        data = {"run_id": run_id, **props}
        data["metrics"] = json.loads(str(props.get("metrics_json") or "{}"))
        return cls.from_json(data)


@dataclass(slots=True)
class RunResult:
    """A finished run: the samples it took, its events, how it ended and its metrics."""

    info: RunInfo
    samples: np.ndarray  #: (n, WIDTH) rows in the order of ``schema.NAMES``
    events: list[Event]
    status: Status
    reason: str
    wall_s: float
    deadline_misses: int
    metrics: dict[str, dict[str, float]]
    recording_path: str | None = None
    driver_stats: dict[str, Any] = field(default_factory=dict)  #: link counters (hardware)

    def column(self, name: str) -> np.ndarray:
        """One signal by name (see :mod:`heli_service.schema`)."""
        return self.samples[:, COLUMN[name]]

    @property
    def realtime(self) -> bool:
        """The run was paced to the wall clock (lateness and deadline misses mean something)."""
        return self.info.config.realtime

    def lateness(self) -> dict[str, float]:
        """Loop lateness p50 / p99 / max [s] (0 for runs not paced to the wall clock)."""
        late = self.column("lateness_s")
        if len(late) == 0:
            return {"p50_s": 0.0, "p99_s": 0.0, "max_s": 0.0}
        p50, p99 = np.percentile(late, [50, 99])
        return {"p50_s": float(p50), "p99_s": float(p99), "max_s": float(late.max())}

    def summary(self) -> RunSummary:
        """How the run ended: the one shape the CLI, recording and service use."""
        return RunSummary(
            run_id=self.info.run_id,
            status=self.status,
            reason=self.reason,
            samples=len(self.samples),
            deadline_misses=self.deadline_misses,
            wall_s=self.wall_s,
            recording=self.recording_path,
            metrics=self.metrics,
        )

    def to_json(self) -> dict[str, Any]:
        """Everything but the samples and events, JSON-safe (∞ and NaN become null)."""
        return json_safe(
            {
                **self.summary().to_json(),
                "variant": str(self.info.variant),
                "plant": self.info.plant_kind,
                "lateness": self.lateness(),
                "driver": self.driver_stats,
                "outcome": str(self.outcome),
            }
        )

    @property
    def outcome(self) -> Outcome:
        """What the run achieved (tracked, degraded, lost, infeasible): :func:`run_outcome`."""
        return run_outcome(self.metrics, self.status)


def run_stopped(
    run_id: str, step: int, time_s: float, status: Status, reason: str, samples: int, misses: int
) -> Event:
    """The ``run_stopped`` event: how run ``run_id`` ended (the loop's, or the service's own
    for a run whose loop could not tell it)."""
    return Event(
        step,
        time_s,
        EventKind.RUN_STOPPED,
        f"run {run_id} ended: {status}" + (f" ({reason})" if reason else ""),
        {
            "status": str(status),
            "reason": reason,
            "samples": samples,
            "deadline_misses": misses,
        },
    )


def new_run_info(cfg: Config, plant_kind: str) -> RunInfo:
    """A readable, unique, time-sortable run id: ``20261213T080102Z-ppc-3fa2c1``."""
    now = datetime.now(UTC)
    variant = cfg.run.variant
    run_id = f"{now:%Y%m%dT%H%M%SZ}-{variant}-{uuid.uuid4().hex[:6]}"
    return RunInfo(run_id, now, variant, plant_kind, cfg)


def funnel_counts(events: Iterable[Event]) -> tuple[int, int]:
    """Funnel events per axis (pitch, yaw)."""
    counts = [0, 0]
    for event in events:
        if event.kind is EventKind.FUNNEL:
            counts[AXES.index(str(event.data["axis"]))] += 1
    return counts[0], counts[1]


def metrics_of(
    samples: np.ndarray, events: Iterable[Event], cfg: Config
) -> dict[str, dict[str, float]]:
    """The metrics of a sample table and its events under the run's config ``cfg`` (live
    runs and read-back runs alike): the original funnel of the run's law (:func:`original_funnel`),
    the settling window and band and the period from ``cfg.run``."""

    def pair(name: str) -> np.ndarray:
        return samples[:, [COLUMN[f"{name}_pitch"], COLUMN[f"{name}_yaw"]]]

    time_s = samples[:, COLUMN["time_s"]]
    law = law_of(cfg.run.variant)
    if not law.funnel:  # no funnel to judge, no decoupling share: those metrics are not had
        nothing = np.full((len(samples), 2), np.nan)
        measured = run_metrics(
            time_s,
            pair("e"),
            nothing,
            pair("v"),
            pair("u"),
            (0, 0),
            cfg.run.settle_s,
            original_bounds=np.full(len(samples), np.inf),
            psi=nothing,
            period_s=1.0 / cfg.run.rate_hz,
            settling_band_rad=cfg.run.settling_band_rad,
        )
        return {
            axis: {k: v for k, v in values.items() if k not in FUNNEL_METRICS}
            for axis, values in measured.items()
        }
    return run_metrics(
        time_s,
        pair("e"),
        pair("bound"),
        pair("v"),
        pair("u"),
        funnel_counts(events),
        cfg.run.settle_s,
        original_bounds=original_funnel(time_s, cfg),
        psi=pair("psi"),
        period_s=1.0 / cfg.run.rate_hz,
        settling_band_rad=cfg.run.settling_band_rad,
        law_uses_psi=cfg.run.variant is not Variant.NO_PPC,  # classic: Ψ is e/ρ
        v_cross=pair("v_cross"),
    )


def original_funnel(time_s: np.ndarray, cfg: Config) -> np.ndarray:
    """The half-width [rad] of the run's original funnel (clock from t = 0) at ``time_s`` [s]:
    ρ(t) for conventional PPC, I(ω(t)) from the controller's k_m, λ, ϑ otherwise."""
    law = cfg.controller
    if cfg.run.variant is Variant.CLASSIC_PPC:
        rho0, rho_inf, decay = cfg.controller_params().classic_funnel()
        return classic_original_bound(time_s, rho0, rho_inf, decay)
    return original_bound(time_s, law.k_m, law.decay, law.vartheta)


#: How a run ended that loses it whatever its samples say: a safety trip, a driver fault, a
#: loop that raised.
LOST_STATUSES = frozenset({Status.TRIPPED, Status.FAULT, Status.FAILED})


def run_outcome(metrics: Mapping[str, Mapping[str, float]], status: str | None) -> Outcome:
    """The outcome of a run (DESIGN §9) from its metrics and how it ended (``status``, a
    :class:`Status` value; None: unknown, the samples alone decide).

    A status named ``infeasible`` (conventional PPC refusing x0, when :class:`Status` has it)
    is :attr:`Outcome.INFEASIBLE`; a safety trip, a fault or a failure is ``lost``; otherwise
    :func:`~heli_service.core.metrics.tracking_outcome` of the samples.
    """
    if status is not None and str(status) == Outcome.INFEASIBLE:  # the hook for that status
        return Outcome.INFEASIBLE
    if status is not None and str(status) in LOST_STATUSES:
        return Outcome.LOST
    return tracking_outcome(metrics)


def json_safe(value: Any) -> Any:
    """A copy that JSON can carry: non-finite floats become None (in dicts and lists)."""
    if isinstance(value, Mapping):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
