"""The entity contract of a recording (DESIGN §6): the one source the writer, the reader, the
comparison and the dashboards use for entity paths, series, colours, panels, the events
entity, the property names and the root of compared runs.

Each recorded entity is one :class:`Entity` in :data:`ENTITY_TABLE`: where it lives, which
signal columns of :mod:`heli_service.schema` it carries, how its series are named and
coloured, and the dashboard panel that shows it. Everything else here is derived from it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from heli_service.core.kernels.layout import OWN_SIGNALS
from heli_service.core.laws import law_of, remember_recorded
from heli_service.core.model import SEED_U_MAX_V
from heli_service.schema import EventKind, Variant, law_signals

APPLICATION_ID = "heli_2dof"

PARTIAL_SUFFIX = ".partial"

#: The timelines every entity is logged on: the sample's own clock (a duration) and its index.
TIME_TIMELINE = "time"
STEP_TIMELINE = "step"

#: Series colours (RGBA): pitch-like, yaw-like, a reference and a funnel bound.
PITCH_COLOR = 0x1F77B4FF
YAW_COLOR = 0xD62728FF
REFERENCE_COLOR = 0x222222FF
BOUND_COLOR = 0x888888FF

#: v is shown up to this many times the plant's voltage limit (the dashboards' v panels, the
#: figure's v panels); U(v), never beyond the limit, up to :data:`U_ZOOM` times it.
V_ZOOM = 3.0
#: the error panels show the first this many seconds [s], as the figure's (e)/(f) do: after
#: the transient, e is ~1e-4 rad and a whole run's ±I would flatten it to a line
ERROR_WINDOW_S = 2.0
U_ZOOM = 1.1


@dataclass(frozen=True, slots=True)
class Entity:
    """One recorded entity and the panel that shows it.

    ``columns`` are signal names; with ``funnel`` the second one is a funnel half-width,
    recorded as the pair +I, −I (so ``series`` has one name more than ``columns``).
    """

    path: str  #: sub-path under a run: ``/<path>``, or ``/runs/<label>/<path>`` in a comparison
    columns: tuple[str, ...]
    series: tuple[str, ...]  #: series names, one per recorded column
    colors: tuple[int, ...]  #: RGBA, one per recorded column
    panel: str  #: the dashboard panel's title
    #: the panel's y range (None: automatic); with ``volts``, in multiples of the voltage limit
    y_range: tuple[float, float] | None = None
    volts: bool = False
    funnel: bool = False
    compared: bool = True  #: has a panel in the comparison dashboard


#: Per axis: its name (the signal suffix), its symbol and its colour.
#: each axis's symbol in titles and labels (θ pitch, φ yaw, as the seed writes them)
AXIS_SYMBOLS = {"pitch": "θ", "yaw": "φ"}
AXIS_STYLES = (
    ("pitch", AXIS_SYMBOLS["pitch"], PITCH_COLOR),
    ("yaw", AXIS_SYMBOLS["yaw"], YAW_COLOR),
)


#: the letters of the figure's panels (``heli compare``'s PNG, record/figure.py) that each
#: axis's tracking and error panels match: (a)/(b) tracking, (e)/(f) e and ±I, first 2 s
PANEL_LETTERS = {"pitch": ("a", "e"), "yaw": ("b", "f")}


def _tracking(axis: str, symbol: str, color: int) -> Entity:
    return Entity(
        f"tracking/{axis}",
        (axis, f"{axis}_ref"),
        (symbol, f"{symbol}_d"),
        (color, REFERENCE_COLOR),
        f"({PANEL_LETTERS[axis][0]}) {axis} {symbol} vs {symbol}_d [rad]",
    )


def _error(axis: str, symbol: str, color: int) -> Entity:
    return Entity(
        f"error/{axis}",
        (f"e_{axis}", f"bound_{axis}"),
        (f"e_{symbol}", "+I", "−I"),
        (color, BOUND_COLOR, BOUND_COLOR),
        f"({PANEL_LETTERS[axis][1]}) {axis} error e_{symbol}, ±I(ω) [rad], first {ERROR_WINDOW_S:g} s",
        (-0.3, 0.3),
        funnel=True,
    )


def _without_funnel(entity: Entity) -> Entity:
    """An error entity of a law without a funnel: e alone, at the same path."""
    return replace(
        entity,
        columns=entity.columns[:1],
        series=entity.series[:1],
        colors=entity.colors[:1],
        panel=entity.panel.split(",")[0] + f" [rad], first {ERROR_WINDOW_S:g} s",
        funnel=False,
    )


ENTITY_TABLE: tuple[Entity, ...] = (
    *(_tracking(*style) for style in AXIS_STYLES),
    *(_error(*style) for style in AXIS_STYLES),
    Entity(
        "control/v",
        ("v_pitch", "v_yaw"),
        ("v_p", "v_y"),
        (PITCH_COLOR, YAW_COLOR),
        f"(g, h) control v [V] (zoomed to ±{V_ZOOM:g}·U_max)",
        (-V_ZOOM, V_ZOOM),
        volts=True,
    ),
    Entity(
        "control/v_cross",
        ("v_cross_pitch", "v_cross_yaw"),
        ("v_p from yaw", "v_y from pitch"),
        (PITCH_COLOR, YAW_COLOR),
        "decoupling share of v [V]: what each axis's v spends on the other's input",
        (-V_ZOOM, V_ZOOM),
        volts=True,
    ),
    Entity(
        "control/u",
        ("u_pitch", "u_yaw"),
        ("U_p", "U_y"),
        (PITCH_COLOR, YAW_COLOR),
        "(i, j) applied U(v) [V]",
        (-U_ZOOM, U_ZOOM),
        volts=True,
    ),
    Entity(
        "control/integral",
        ("integral_pitch", "integral_yaw"),
        ("∫e_θ", "∫e_φ"),
        (PITCH_COLOR, YAW_COLOR),
        "integrators ∫e [rad·s] (lqr_i, pid)",
    ),
    Entity("nn/weight_norm", ("weight_norm",), ("‖Ŵ‖_F",), (0x2CA02CFF,), "NN weight norm ‖Ŵ‖_F"),
    Entity(
        "adaptive/xi_hat",
        ("xi_hat_pitch", "xi_hat_yaw"),
        ("Ξ̂_p", "Ξ̂_y"),
        (PITCH_COLOR, YAW_COLOR),
        "adaptive Ξ̂",
    ),
    Entity(
        "ppc/psi",
        ("psi_pitch", "psi_yaw"),
        ("Ψ_p", "Ψ_y"),
        (PITCH_COLOR, YAW_COLOR),
        "Ψ (|Ψ| < 1 inside the funnel)",
        (-1.05, 1.05),
    ),
    Entity(  # extends DESIGN §6: ω beside the bound, finite where I(ω) is ∞ (a funnel start)
        "funnel/omega",
        ("omega_pitch", "omega_yaw"),
        ("ω_p", "ω_y"),
        (PITCH_COLOR, YAW_COLOR),
        "funnel ω(t) in force (1: a funnel start, I = ∞)",
        (0.0, 1.05),
    ),
    Entity(  # extends DESIGN §6: where the funnel in force restarted (a re-anchor resets it)
        "funnel/clock",
        ("funnel_clock_pitch", "funnel_clock_yaw"),
        ("clock_p", "clock_y"),
        (PITCH_COLOR, YAW_COLOR),
        "funnel clock [s] (time since the funnel in force started)",
    ),
    Entity(  # extends DESIGN §6: the rates the controller saw
        "state/rates",
        ("pitch_rate", "yaw_rate"),
        ("θ̇", "φ̇"),
        (PITCH_COLOR, YAW_COLOR),
        "rates θ̇, φ̇ [rad/s]",
    ),
    Entity(
        "timing",
        ("period_s", "compute_s", "lateness_s"),
        ("period", "compute", "lateness"),
        (0x9467BDFF, 0x8C564BFF, 0xE377C2FF),
        "loop timing [s]",
        compared=False,  # each run's own machine noise, not a property of the controller
    ),
    Entity(
        "control/limit",
        ("u_limit_pitch", "u_limit_yaw"),
        ("U_max,p", "U_max,y"),
        (PITCH_COLOR, YAW_COLOR),
        "voltage limit in force [V] (a soft start ramps it from 0)",
        (0.0, U_ZOOM),
        volts=True,
    ),
)


def panel_range(entity: Entity, volts_v: float = SEED_U_MAX_V) -> tuple[float, float] | None:
    """``entity``'s y range on a dashboard, given the plant's largest voltage limit [V]."""
    if entity.y_range is None or not entity.volts:
        return entity.y_range
    lo, hi = entity.y_range
    return lo * volts_v, hi * volts_v


#: The panels of the dashboards' first tab, the figure's (a)-(j): tracking, errors, v, U; the
#: other entities are on the second
FIGURE_PANELS = (
    "tracking/pitch", "tracking/yaw", "error/pitch", "error/yaw", "control/v", "control/u",
)  # fmt: skip

#: A plug-in law's own signals (extends DESIGN §6), its series named by the law
#: (:attr:`~heli_service.core.laws.Law.labels`): this entry is how a reader finds them.
OWN_ENTITY = Entity(
    "law/signals",
    OWN_SIGNALS,
    OWN_SIGNALS,
    (0x2CA02CFF, 0x9467BDFF, 0x8C564BFF, 0xE377C2FF),
    "the law's own signals",
    compared=False,  # each plug-in its own; a comparison shows what every law has
)

#: Sub-path → entity, in panel order (a plug-in's own signals last).
ENTITIES: Mapping[str, Entity] = {entity.path: entity for entity in (*ENTITY_TABLE, OWN_ENTITY)}


def own_entity(labels: tuple[tuple[str, str], ...]) -> Entity:
    """:data:`OWN_ENTITY` for a law whose own signals are ``labels`` ((name, unit) each)."""
    n = len(labels)
    shown = ", ".join(f"{name} [{unit}]" if unit else name for name, unit in labels)
    return replace(
        OWN_ENTITY,
        columns=OWN_SIGNALS[:n],
        series=tuple(name for name, _ in labels),
        colors=OWN_ENTITY.colors[:n],
        panel=f"the law's own signals: {shown}",
    )


def recorded_labels(properties: Mapping[str, Any]) -> tuple[tuple[str, str], ...]:
    """A plug-in law's own signals as its recording's ``heli`` properties name them (its
    ``law_json``), or none."""
    try:
        design = json.loads(str(properties.get("law_json") or "{}"))
    except ValueError:
        return ()
    signals = design.get("signals", ()) if isinstance(design, dict) else ()
    return tuple((str(pair[0]), str(pair[1])) for pair in signals if len(pair) == 2)


def recorded_entities(properties: Mapping[str, Any]) -> tuple[Entity, ...]:
    """:func:`entities_of` the law a run's ``heli`` properties name, a plug-in's own signals
    too when this process has not loaded it (a recorder's process, a reader)."""
    variant = str(properties.get("variant", Variant.PPC))
    remember_recorded(variant, recorded_labels(properties))
    return entities_of(variant)


def entities_of(variant: str) -> tuple[Entity, ...]:
    """The entities a run of the law ``variant`` records, in panel order: those whose signals
    the law has (:func:`heli_service.schema.law_signals`); a law without a funnel records its
    errors without a bound."""
    signals = set(law_signals(variant))
    chosen = []
    for entity in ENTITY_TABLE:
        if set(entity.columns) <= signals:
            chosen.append(entity)
        elif entity.funnel and entity.columns[0] in signals:
            chosen.append(_without_funnel(entity))
    labels = law_of(variant).labels
    if labels:
        chosen.append(own_entity(labels))
    return tuple(chosen)


#: A live view's one entity: every entity's series side by side, in :data:`ENTITY_TABLE`'s
#: order, so a block of samples is one message (a browser's viewer takes in ~10 ms of
#: messages per frame, and on a 2-core machine without a GPU it draws ~1 frame a second:
#: thirteen entities' worth fell ever further behind). Its panels are those of a recording.
LIVE_ENTITY = "live"


def _live_slices() -> dict[str, slice]:
    slices, start = {}, 0
    for entity in ENTITY_TABLE:
        slices[entity.path] = slice(start, start + len(entity.series))
        start += len(entity.series)
    return slices


#: Sub-path of a recording's entity → its series' columns in :data:`LIVE_ENTITY`.
LIVE_SLICES: Mapping[str, slice] = _live_slices()
#: :data:`LIVE_ENTITY`'s series names and colours, column by column (its entities' own)
LIVE_SERIES: tuple[str, ...] = tuple(name for entity in ENTITY_TABLE for name in entity.series)
LIVE_COLORS: tuple[int, ...] = tuple(color for entity in ENTITY_TABLE for color in entity.colors)


EVENTS_ENTITY = "events"
EVENTS_PANEL = "events"
#: Beside its text line, each event carries its kind and its data (JSON) under these names.
EVENT_KIND_FIELD = "kind"
EVENT_DATA_FIELD = "data"


#: Log level of an event in the viewer (INFO for the kinds not named).
EVENT_LEVELS: Mapping[EventKind, str] = {
    EventKind.FAULT: "ERROR",
    EventKind.ESTOP: "ERROR",
    EventKind.FUNNEL: "WARN",
    EventKind.RIG_CHECK: "WARN",
    EventKind.SATURATION: "DEBUG",
}


#: The live dashboard's rolling window (``heli monitor --view``): each panel shows the last
#: this many seconds before the time cursor [s].
LIVE_WINDOW_S = 10.0
#: Samples per second a live view gets [Hz] (the file keeps every sample). A browser's viewer
#: on a 2-core machine fell ever further behind a 1 kHz stream (38 s behind after 40 s).
LIVE_RATE_HZ = 100.0

#: A comparison recording holds run ``<label>`` under ``/<RUNS_ROOT>/<label>/``.
RUNS_ROOT = "runs"

#: Per-run colours in a comparison: run i's pitch-like and yaw-like series (run 0 = defaults).
RUN_PALETTES = (
    (PITCH_COLOR, YAW_COLOR),
    (0xFF7F0EFF, 0x9467BDFF),
    (0x2CA02CFF, 0x8C564BFF),
    # five: the seed's three variants beside the two baselines, each run its own colour
    (0x17BECFFF, 0xBCBD22FF),
    (0xE377C2FF, 0x393B79FF),  # not grey: the bounds are
)


def run_colors(entity: Entity, index: int, comparison: bool = True) -> tuple[int, ...]:
    """``entity``'s series colours for run ``index`` of a comparison: its pitch-like and
    yaw-like colours swapped for that run's palette (run 0 keeps the contract's), and a series
    with a colour of its own (‖Ŵ‖_F's green) in the run's pitch colour, so that every run has
    its own colour on every panel; the reference and the bounds keep theirs (the bounds take
    the run's colour in the dashboard, :func:`dashboards.blueprints.comparison`). Not in a
    ``comparison``: the contract's colours."""
    if not comparison:
        return entity.colors
    pitch, yaw = RUN_PALETTES[index % len(RUN_PALETTES)]
    recolor = {PITCH_COLOR: pitch, YAW_COLOR: yaw, REFERENCE_COLOR: REFERENCE_COLOR}
    recolor[BOUND_COLOR] = BOUND_COLOR
    return tuple(recolor.get(color, pitch) for color in entity.colors)


#: Recording properties: a run's identity and config, its outcome, a comparison's run order.
HELI_PROPERTIES = "heli"
RESULT_PROPERTIES = "result"
COMPARISON_PROPERTIES = "comparison"
COMPARISON_LABELS = "labels"  #: the comparison's run labels in order (JSON list)


def run_root(label: str) -> str:
    """The root of run ``label`` inside a comparison recording: ``runs/<label>``."""
    return f"{RUNS_ROOT}/{label}"


def entity_path(root: str, name: str) -> str:
    """``/<root>/<name>``, or ``/<name>`` for a plain run (root "")."""
    root = root.strip("/")
    return f"/{root}/{name}" if root else f"/{name}"


def property_name(root: str, name: str) -> str:
    """Property ``name`` of the run under ``root``: ``runs/ppc`` + ``heli`` → ``runs.ppc.heli``.

    Rerun escapes '/' inside a property name, so the parts are joined with '.'.
    """
    root = root.strip("/")
    return f"{root.replace('/', '.')}.{name}" if root else name


def property_path(root: str, name: str) -> str:
    """The entity a property ``name`` (of the run under ``root``) is stored at when read back."""
    return f"/__properties/{property_name(root, name)}"
