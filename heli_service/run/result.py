"""What a run is: its identity, its events and its result (samples, status, metrics)."""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np

from heli_service import __version__
from heli_service.config import Config
from heli_service.run.schema import COLUMN


@dataclass(frozen=True, slots=True)
class Event:
    """Something worth a line in the log: run start/end, funnel, saturation, fault, e-stop."""

    step: int
    time_s: float
    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class RunInfo:
    """Identity of a run, known before its first sample."""

    run_id: str
    started_utc: datetime
    variant: str  #: "ppc" or "no_ppc"
    plant_kind: str
    config: Config
    version: str = __version__

    @property
    def period_s(self) -> float:
        return 1.0 / self.config.run.rate_hz


@dataclass(slots=True)
class RunResult:
    """A finished run: the samples it took, its events, how it ended and its metrics."""

    info: RunInfo
    samples: np.ndarray  #: (n, WIDTH) rows in the order of ``signals.NAMES``
    events: list[Event]
    status: str  #: "completed", "stopped", "estopped", "tripped", "fault", "interrupted"
    reason: str
    wall_s: float
    deadline_misses: int
    metrics: dict[str, dict[str, float]]
    recording_path: str | None = None
    driver_stats: dict[str, Any] = field(default_factory=dict)  #: link counters (hardware)

    def column(self, name: str) -> np.ndarray:
        """One signal by name (see :mod:`heli_service.run.schema`)."""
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


def variant_label(global_ppc: bool) -> str:
    """``ppc`` with global prescribed performance, ``no_ppc`` for the ablation."""
    return "ppc" if global_ppc else "no_ppc"


def new_run_info(cfg: Config, plant_kind: str) -> RunInfo:
    """A readable, unique, time-sortable run id: ``20261213T080102Z-ppc-3fa2c1``."""
    now = datetime.now(UTC)
    variant = variant_label(cfg.run.global_ppc)
    run_id = f"{now:%Y%m%dT%H%M%SZ}-{variant}-{uuid.uuid4().hex[:6]}"
    return RunInfo(run_id, now, variant, plant_kind, cfg)
