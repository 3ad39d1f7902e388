"""The vocabulary of a run, each word defined once: its signal table, the plants it can run
on, the variants (the control law's own :class:`Variant`, named here), the kinds of event and
how a run can end.

Each control sample is one row of floats in the column order of :data:`SIGNALS`; the loop,
the telemetry layout, the recording contract and the readers all derive from it. Units: s,
rad, rad/s, V. Axis names are suffixes: ``_pitch`` (θ) and ``_yaw`` (φ).
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from typing import Any

from heli_service.core.controller import SEED_VARIANTS, ControlOutput, Variant
from heli_service.core.kernels.layout import OWN_SIGNALS
from heli_service.core.laws import LAW_ONLY_SIGNALS, law_of
from heli_service.errors import ConfigError

__all__ = [  # Variant is the control law's (core), named here with the rest of a run's words
    "COLUMN",
    "DEFAULT_REALTIME_PRIORITY",
    "NAMES",
    "SIGNALS",
    "UNITS",
    "WIDTH",
    "EventKind",
    "PlantKind",
    "Status",
    "Variant",
    "is_realtime",
    "law_signals",
    "sample_row",
]

SIGNALS: tuple[tuple[str, str], ...] = (
    ("step", "sample index"),
    ("time_s", "s, the driver's clock since run start"),
    ("pitch", "rad"),
    ("yaw", "rad"),
    ("pitch_rate", "rad/s"),
    ("yaw_rate", "rad/s"),
    ("pitch_ref", "rad"),
    ("yaw_ref", "rad"),
    ("e_pitch", "rad"),
    ("e_yaw", "rad"),
    (
        "bound_pitch",
        "rad, half-width I(ω) (classic_ppc: ρ(t)) of the funnel e was measured against; inf at"
        " t = 0",
    ),
    ("bound_yaw", "rad"),
    ("omega_pitch", "ω of the funnel in force, in (k_m, 1]; 1 where the bound is inf"),
    ("omega_yaw", ""),
    (
        "funnel_clock_pitch",
        "s since the funnel in force started (a re-anchor's new one from the next sample)",
    ),
    ("funnel_clock_yaw", "s"),
    ("v_pitch", "V, before saturation"),
    ("v_yaw", "V"),
    ("v_cross_pitch", "V, the decoupling share of v_pitch: what cancels the yaw input's coupling"),
    ("v_cross_yaw", "V"),
    ("integral_pitch", "rad·s, the law's integrator of e (lqr_i, pid)"),
    ("integral_yaw", "rad·s"),
    *(
        (name, "a plug-in law's own signal (its name and unit: the law's signals, in order)")
        for name in OWN_SIGNALS
    ),
    ("u_pitch", "V, applied"),
    ("u_yaw", "V"),
    ("u_limit_pitch", "V, the upper voltage limit in force (a soft start ramps both from 0)"),
    ("u_limit_yaw", "V"),
    ("weight_norm", "Frobenius norm of the NN weights"),
    ("xi_hat_pitch", "adaptive bound estimate"),
    ("xi_hat_yaw", ""),
    ("psi_pitch", "Ψ (classic_ppc: e/ρ), |Ψ| < 1 inside the funnel"),
    ("psi_yaw", ""),
    ("period_s", "s, wall time since the previous sample (offline: the loop's period Ts)"),
    ("compute_s", "s, read to write"),
    ("lateness_s", "s, start of the sample after its deadline (real time only)"),
)

NAMES: tuple[str, ...] = tuple(name for name, _ in SIGNALS)


def _units() -> dict[str, str]:
    """Each signal's unit, as its description states it first (a yaw twin with no words of
    its own takes its pitch twin's); ``1``: dimensionless, or a count."""
    import re

    leading = re.compile(r"^(s|rad|rad/s|rad·s|V)(?=[,\s]|$)")
    units: dict[str, str] = {}
    for name, text in SIGNALS:
        found = leading.match(text)
        twin = units.get(name.replace("_yaw", "_pitch"), "1")
        units[name] = found.group(1) if found else (twin if text == "" else "1")
    return units


#: each signal's unit (s, rad, rad/s, rad·s, V; 1: dimensionless), what exports label it with
UNITS: dict[str, str] = _units()
COLUMN: dict[str, int] = {name: i for i, name in enumerate(NAMES)}
WIDTH = len(NAMES)


def law_signals(variant: str) -> tuple[str, ...]:
    """The signals a run of the law ``variant`` has, in :data:`NAMES` order: every law's
    (the loop's, v, U, e) and that law's own (:mod:`heli_service.core.laws`); a row keeps a
    column for every signal, NaN where the run's law has not that signal."""
    own = set(law_of(variant).own_signals)
    return tuple(name for name in NAMES if name not in LAW_ONLY_SIGNALS or name in own)


#: Where each signal of a loop sample comes from, beyond the law's outputs (``control.<name>``,
#: :class:`~heli_service.core.controller.ControlOutput`'s fields): :func:`sample_row`'s
#: arguments, the measurement's fields and the reference's.
_ROW_SOURCES: dict[str, str] = {
    "step": "step",
    "time_s": "time_s",
    **{name: f"measurement.{name}" for name in ("pitch", "yaw", "pitch_rate", "yaw_rate")},
    "pitch_ref": "reference.pitch",
    "yaw_ref": "reference.yaw",
    "u_pitch": "applied[0]",
    "u_yaw": "applied[1]",
    "u_limit_pitch": "limit[0]",
    "u_limit_yaw": "limit[1]",
    "period_s": "period_s",
    "compute_s": "compute_s",
    "lateness_s": "lateness_s",
    **{name: f"own[{i}]" for i, name in enumerate(OWN_SIGNALS)},
}


def _row_builder() -> Callable[..., tuple]:
    """:func:`sample_row`, written out from :data:`SIGNALS` (one positional tuple: it runs
    every sample, and a loop over names would cost it several µs)."""
    unknown = [n for n in NAMES if n not in _ROW_SOURCES and n not in ControlOutput._fields]
    if unknown:  # a signal added to the table needs a source here or in the law's outputs
        raise ImportError(f"signals without a source in a loop sample: {unknown}")
    values = ", ".join(_ROW_SOURCES.get(name, f"control.{name}") for name in NAMES)
    source = (
        "def sample_row(step, time_s, measurement, reference, control, applied, limit,"
        " period_s, compute_s, lateness_s, own):\n"
        f"    return ({values})\n"
    )
    namespace: dict[str, Any] = {}
    exec(source, namespace)  # noqa: S102  (our own source, from the signal table)
    return namespace["sample_row"]


sample_row = _row_builder()
sample_row.__doc__ = """One row in the order of :data:`SIGNALS`: sample_row(step, time_s, measurement,
reference, control, applied, limit, period_s, compute_s, lateness_s, own).

``measurement`` is a driver's Measurement, ``reference`` a RefSample, ``control`` the
controller's ControlOutput, ``applied`` the voltages the driver wrote [V], ``limit`` the upper
voltage limits in force (pitch, yaw) [V], the timings in s, ``own`` a plug-in law's own
signals (:data:`~heli_service.core.kernels.layout.OWN_SIGNALS`' floats, NaN where it has
none: the Controller's ``own_signals``)."""


#: SCHED_FIFO priority real-time loops (the control loop, the device emulator) ask for by
#: default: 50, mid-range and below the kernel's own threads, as ros2_control asks. Granted
#: where the process may; elsewhere one line says so and the loop runs at normal priority.
#: Measured (benchmarks/bench_bodies.py): it is what keeps a burst of request bodies, the
#: service's Zenoh threads and the recorder from costing the loop deadlines on 2 cores.
DEFAULT_REALTIME_PRIORITY = 50


class PlantKind(StrEnum):
    """What a run drives: the simulator, the serial DAQ bridge, or a Quanser HIL card."""

    SIM = "sim"
    SERIAL = "serial"
    QUANSER = "quanser"

    @property
    def hardware(self) -> bool:
        """A real rig: energised only when confirmed, always paced to the wall clock."""
        return self is not PlantKind.SIM


def is_realtime(realtime: bool, plant: str) -> bool:
    """Paced to the wall clock: asked for (``run.realtime``), and always on hardware."""
    return realtime or PlantKind(plant).hardware


class EventKind(StrEnum):
    """What an event of a run is about; its fields are in the event's ``data``."""

    RUN_STARTED = "run_started"  #: variant, plant, duration_s, rate_hz
    RUN_STOPPED = "run_stopped"  #: status, reason, samples, deadline_misses
    FUNNEL = "funnel"  #: axis, psi, error_rad, action
    SATURATION = "saturation"  #: axis, v, u
    FAULT = "fault"  #: cause ("safety" or "driver")
    ESTOP = "estop"
    REFERENCE = "reference"  #: the new reference (as its config)
    REALTIME = "realtime"  #: a real-time priority that was refused
    DRIVER = "driver"  #: the link's counters
    RECORDER = "recorder"  #: the recording was lost: error, partial (the file left), bytes
    RIG_CHECK = "rig_check"  #: a quanser run with no passed `heli rig check`: path
    SOFT_START = "soft_start"  #: the voltage limits ramp up: soft_start_s, limits
    LIVE_VIEW = "live_view"  #: a live view's own line (not the run's): rate_hz


class Status(StrEnum):
    """How a run ended (``FAILED``: the loop raised; the service reports it)."""

    COMPLETED = "completed"
    STOPPED = "stopped"
    ESTOPPED = "estopped"
    TRIPPED = "tripped"
    FAULT = "fault"
    INTERRUPTED = "interrupted"
    FAILED = "failed"
    #: the law cannot start from the first measurement (classic_ppc: |e(0)| ≥ ρ0); 0 V throughout
    INFEASIBLE = "infeasible"

    @property
    def ok(self) -> bool:
        """Ran to its end, or was stopped as asked: nothing went wrong."""
        return self in (Status.COMPLETED, Status.STOPPED)


def parse_variants(text: str | None) -> list[Variant | str]:
    """``--variants ppc,lqr_i`` → the laws in that order (None: the seed's three, the paper's
    comparison; the baselines lqr_i and pid and installed plug-ins on request); an unknown or
    repeated name is a one-line ConfigError naming it."""
    if text is None:
        return list(SEED_VARIANTS)
    names = [name.strip() for name in text.split(",")]
    laws: list[Variant | str] = []
    for name in names:
        if name in set(Variant):
            laws.append(Variant(name))
            continue
        from heli_service import plugin

        try:
            laws.append(plugin.find(name).name)
        except ConfigError as err:
            raise ConfigError(f"--variants: {err}") from None
    if len(set(names)) != len(names):
        raise ConfigError(f"--variants names a variant twice: {text}")
    return laws
