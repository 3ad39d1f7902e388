"""The entity contract of a recording (DESIGN §6): the one source the writer, the reader and
the dashboards use for entity paths, series, panels and the root of compared runs."""

from __future__ import annotations

from collections.abc import Mapping

from heli_service.run.schema import EventKind

APPLICATION_ID = "heli_2dof"


PARTIAL_SUFFIX = ".partial"


#: Entity → (signal columns, series names, colours). ``bound_*`` columns expand to ±I(ω).
ENTITIES: Mapping[str, tuple[tuple[str, ...], tuple[str, ...], tuple[int, ...]]] = {
    "tracking/pitch": (("pitch", "pitch_ref"), ("θ", "θ_d"), (0x1F77B4FF, 0x222222FF)),
    "tracking/yaw": (("yaw", "yaw_ref"), ("φ", "φ_d"), (0xD62728FF, 0x222222FF)),
    "error/pitch": (
        ("e_pitch", "bound_pitch"),
        ("e_θ", "+I", "−I"),
        (0x1F77B4FF, 0x888888FF, 0x888888FF),
    ),
    "error/yaw": (
        ("e_yaw", "bound_yaw"),
        ("e_φ", "+I", "−I"),
        (0xD62728FF, 0x888888FF, 0x888888FF),
    ),
    "state/rates": (
        ("pitch_rate", "yaw_rate"),
        ("θ̇", "φ̇"),
        (0x1F77B4FF, 0xD62728FF),
    ),  # extends the contract: the rates the controller saw
    "control/v": (("v_pitch", "v_yaw"), ("v_p", "v_y"), (0x1F77B4FF, 0xD62728FF)),
    "control/u": (("u_pitch", "u_yaw"), ("U_p", "U_y"), (0x1F77B4FF, 0xD62728FF)),
    "nn/weight_norm": (("weight_norm",), ("‖Ŵ‖_F",), (0x2CA02CFF,)),
    "adaptive/xi_hat": (("xi_hat_pitch", "xi_hat_yaw"), ("Ξ̂_p", "Ξ̂_y"), (0x1F77B4FF, 0xD62728FF)),
    "ppc/psi": (("psi_pitch", "psi_yaw"), ("Ψ_p", "Ψ_y"), (0x1F77B4FF, 0xD62728FF)),
    "timing": (
        ("period_s", "compute_s", "lateness_s"),
        ("period", "compute", "lateness"),
        (0x9467BDFF, 0x8C564BFF, 0xE377C2FF),
    ),
}


#: Entities whose second column is a funnel half-width, recorded as the pair +I, −I.
FUNNEL_ENTITIES = frozenset({"error/pitch", "error/yaw"})


EVENTS_ENTITY = "events"


#: Log level of an event in the viewer (INFO for the kinds not named).
EVENT_LEVELS: Mapping[EventKind, str] = {
    EventKind.FAULT: "ERROR",
    EventKind.ESTOP: "ERROR",
    EventKind.FUNNEL: "WARN",
    EventKind.SATURATION: "DEBUG",
}


def entity_path(root: str, name: str) -> str:
    """``/<root>/<name>``, or ``/<name>`` for a plain run (root "")."""
    return f"/{root}/{name}" if root else f"/{name}"


#: Per-run colours in a comparison: run i's pitch-like and yaw-like series (run 0 = defaults).
RUN_PALETTES = ((0x1F77B4FF, 0xD62728FF), (0xFF7F0EFF, 0x9467BDFF), (0x2CA02CFF, 0x8C564BFF))


def property_name(root: str, name: str) -> str:
    """Property ``name`` of the run under ``root``: ``runs/ppc`` + ``heli`` → ``runs.ppc.heli``.

    Rerun escapes '/' inside a property name, so the parts are joined with '.'.
    """
    return f"{root.replace('/', '.')}.{name}" if root else name


RUNS_ROOT = "runs"


#: Panel title → (sub-path under a run, y range or None for automatic).
PANELS: tuple[tuple[str, str, tuple[float, float] | None], ...] = (
    ("(a) pitch θ vs θ_d [rad]", "tracking/pitch", None),
    ("(a) yaw φ vs φ_d [rad]", "tracking/yaw", None),
    ("(b) pitch error e_θ, ±I(ω) [rad]", "error/pitch", (-0.3, 0.3)),
    ("(b) yaw error e_φ, ±I(ω) [rad]", "error/yaw", (-0.3, 0.3)),
    ("(c) control v [V] (zoomed to ±3·24 V)", "control/v", (-72.0, 72.0)),
    ("(d) applied U(v) [V]", "control/u", (-26.0, 26.0)),
    ("NN weight norm ‖Ŵ‖_F", "nn/weight_norm", None),
    ("adaptive Ξ̂", "adaptive/xi_hat", None),
    ("Ψ (|Ψ| < 1 inside the funnel)", "ppc/psi", (-1.05, 1.05)),
    ("loop timing [s]", "timing", None),
)
