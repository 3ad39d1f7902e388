"""One place that makes a run ready to start: every check that needs no plant, its identity,
where it is recorded, and what it must say as it starts.

``heli run``, ``heli rig check``'s closed-loop step and the service's ``start`` each call
:func:`prepare_run`, then open the plant (:func:`~heli_service.run.plant.open_plant`) and run
the loop (:func:`~heli_service.run.loop.run_experiment`): a start refused here has touched
nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from heli_service.config import Config
from heli_service.run.result import RunInfo, new_run_info
from heli_service.run.rig_check import start_warnings
from heli_service.run.safety import check_reference, check_start
from heli_service.schema import EventKind, PlantKind, Variant


@dataclass(frozen=True, slots=True)
class PreparedRun:
    """A run that passed its start checks and has not touched its plant yet."""

    info: RunInfo  #: its identity, provenance and whole config
    #: where its recording goes (whether it is recorded is ``config.recording.enabled``, or
    #: the service's: it records every run)
    recording: Path
    #: (kind, line) events the run starts with (a quanser rig without a passed rig check)
    warnings: tuple[tuple[EventKind, str], ...]

    @property
    def config(self) -> Config:
        return self.info.config


def prepare_run(
    cfg: Config,
    *,
    record: Path | None = None,
    folder: Path | None = None,
    config_file: Path | None = None,
) -> PreparedRun:
    """Check a start of ``cfg`` and name the run; ConfigError (or DriverError: a quanser card
    without its amplifier gains) before anything is opened.

    The checks: a plug-in law is installed (or loadable from ``run.law_from``) and its
    ``[controller.law]`` valid, the safety envelope and the voltage ceilings
    (:func:`~heli_service.run.safety.check_start`), a reference that stays inside 90 % of the
    envelope and, on hardware, within what the rig can follow
    (:func:`~heli_service.run.safety.check_reference`). The recording goes to ``record``, else
    to ``folder`` (default ``recording.dir``) under the run's name. ``config_file`` is the file
    ``cfg`` was loaded from: a quanser rig's passed ``heli rig check`` is kept per config.
    """
    check_start(cfg)
    check_reference(cfg.reference, cfg)
    if not isinstance(cfg.run.variant, Variant):  # a plug-in: found, its parameters valid
        cfg.controller_params()
    if cfg.plant.kind is PlantKind.QUANSER:
        from drivers.quanser import require_gains

        require_gains(cfg.plant.quanser.build())
    warnings = tuple(start_warnings(cfg, config_file))
    info = new_run_info(cfg, cfg.plant.kind)
    if record is None:
        record = Path(cfg.recording.dir if folder is None else folder) / info.recording_name
    return PreparedRun(info, record, warnings)
