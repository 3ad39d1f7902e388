"""What ``heli serve`` and its clients share (DESIGN §5): keys, requests, the state layout.

Keys, for a rig id ``<rig>``::

    heli/<rig>/state            every control sample, binary (layout below)
    heli/<rig>/event/<kind>     JSON: run_started, run_stopped, funnel, saturation, fault, estop
    heli/<rig>/cmd/<op>         queryables of the service: start, stop, estop, status, reference,
                                lease (an attached operator renews its run's lease)
    heli/<rig>/schema/state     queryable: the state layout as JSON
    heli/<rig>/run/info         JSON: the run's identity and full config (the ``heli`` properties
                                of its recording), put at each start; a queryable answers
                                with the latest, for a monitor that joins mid-run
    heli/<rig>/alive/service    liveliness token of the service
    heli/<rig>/alive/operator/<id>  liveliness token of an attached operator (``cmd start --attach``)

State layout ``heli.state.v6``: one little-endian C struct per sample, ``struct`` format
:data:`STATE_STRUCT` (an unsigned 64-bit ``step`` then float64s), fields in the order of
:data:`STATE_FIELDS`, units as in :mod:`heli_service.schema`. The encoding of every sample
is ``application/octet-stream;heli.state.v6`` and its attachment is the run id (UTF-8), so a
subscriber in any language can decode it: 8 + 8·(n−1) bytes, no padding.

Commands (:class:`Op`) carry a JSON body (:class:`StartRequest`, a reference config) and get
a JSON reply: :class:`Started`, :class:`Stopped`, :class:`ReferenceSet`, :class:`StatusReply`,
or an error reply ``{"error": "<one line>"}``. Events are JSON (:class:`EventMessage`). The
service builds these types and the clients parse them: neither side spells a field twice.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from enum import StrEnum
from operator import itemgetter
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from heli_service import config as config_mod
from heli_service.config import Finite, ReferenceConfig
from heli_service.errors import ConfigError, HeliError
from heli_service.run.result import Event, RunSummary, json_safe
from heli_service.schema import COLUMN, NAMES, EventKind, PlantKind, Status, Variant

#: v2: axis suffixes _pitch / _yaw throughout (v_p → v_pitch); v3: ω and the funnel clock per
#: axis after the bounds (omega_pitch, omega_yaw, funnel_clock_pitch, funnel_clock_yaw); v4: the
#: voltage limits in force after the applied voltages (u_limit_pitch, u_limit_yaw); v5: the
#: decoupling share of v after v (v_cross_pitch, v_cross_yaw)
SCHEMA_NAME = "heli.state.v6"
#: Every signal but ``period_s`` (a subscriber measures its own arrival times).
STATE_FIELDS: tuple[str, ...] = tuple(name for name in NAMES if name != "period_s")
STATE_STRUCT = "<Q" + "d" * (len(STATE_FIELDS) - 1)
STATE_SIZE = struct.calcsize(STATE_STRUCT)
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_RIG = "rig1"

MAX_DURATION_S = 3600.0
MAX_SEED = 2**32  #: a seed is below this (numpy's legacy seeds are 32-bit)


class Op(StrEnum):
    """An operator command: the last chunk of ``heli/<rig>/cmd/<op>``."""

    START = "start"
    STOP = "stop"
    ESTOP = "estop"
    STATUS = "status"
    REFERENCE = "reference"
    LEASE = "lease"  #: an attached operator renews its run's lease

    @classmethod
    def parse(cls, text: str) -> Op:
        """The op named ``text``, or a RequestError listing the ops."""
        try:
            return cls(text)
        except ValueError:
            raise RequestError(f"unknown command '{text}'; commands: {', '.join(OPS)}") from None


OPS: tuple[Op, ...] = tuple(Op)


#: how long ``stop`` waits for the run to end before it answers without the outcome: a
#: normal end takes ~0.2-0.3 s; a stalled recorder can hold the end for
#: ``recording.close_timeout_s``, and an operator's stop must not wait for that [s]
STOP_ANSWER_S = 0.8


class ServiceState(StrEnum):
    """What the service is doing: nothing, opening a run's plant and taps, running it, or
    closing its taps (the loop is over, 0 V written; the recording is being closed)."""

    IDLE = "idle"
    STARTING = "starting"
    RUNNING = "running"
    STOPPING = "stopping"


def schema() -> dict[str, Any]:
    """The served description of the state layout."""
    return {"name": SCHEMA_NAME, "struct": STATE_STRUCT, "fields": list(STATE_FIELDS)}


def state_key(rig: str) -> str:
    """Key of the per-sample state."""
    return f"heli/{rig}/state"


def event_key(rig: str, kind: EventKind | str) -> str:
    """Key of one kind of event."""
    return f"heli/{rig}/event/{kind}"


def cmd_key(rig: str, op: Op | str) -> str:
    """Key of one operator command (a queryable)."""
    return f"heli/{rig}/cmd/{op}"


def schema_key(rig: str) -> str:
    """Key of the served state layout."""
    return f"heli/{rig}/schema/state"


def run_info_key(rig: str) -> str:
    """Key of the current (or last) run's identity and config, as JSON."""
    return f"heli/{rig}/run/info"


def alive_key(rig: str, service: str = "service") -> str:
    """Key of a liveliness token."""
    return f"heli/{rig}/alive/{service}"


def state_packer() -> Callable[[Sequence[float]], bytes]:
    """A packer of one loop row (columns of :data:`~heli_service.schema.NAMES`) into the
    state struct; it runs on the control thread, every sample."""
    pick = itemgetter(*(COLUMN[name] for name in STATE_FIELDS))
    pack = struct.Struct(STATE_STRUCT).pack

    def packed(row: Sequence[float]) -> bytes:
        values = pick(row)
        return pack(int(values[0]), *values[1:])

    return packed


def decode_state(
    payload: bytes, layout: Mapping[str, Any] | None = None
) -> dict[str, float] | None:
    """One sample as ``{field: value}``, decoded with ``layout`` (the served schema); None
    when ``payload`` is not a sample of that layout (another size: anyone may put on the key)."""
    layout = layout or schema()
    try:
        values = struct.unpack(layout["struct"], payload)
    except struct.error:
        return None
    return dict(zip(layout["fields"], values, strict=True))


def operator_key(rig: str, operator: str) -> str:
    """Liveliness token of an attached operator: a run started with it stops when it goes."""
    return f"heli/{rig}/alive/operator/{operator}"


def check_rig(rig: str) -> str:
    """A rig id is one key-expression chunk: letters, digits, '_' and '-'."""
    if not rig or any(not (c.isalnum() or c in "_-") for c in rig):
        raise ConfigError(f"rig id {rig!r} must be letters, digits, '_' or '-'")
    return rig


Body = TypeVar("Body", bound=BaseModel)


class RequestError(HeliError):
    """A command request that cannot be carried out; its text is the error reply."""


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StartRequest(_Request):
    """Body of ``cmd/start``; everything optional but checked, numbers strictly (``true`` is
    not a duration). What ``overrides`` may set: :func:`remote_overrides`."""

    plant: PlantKind = PlantKind.SIM  #: hardware as configured for the rig
    #: a classic_ppc start the law cannot make (|e(0)| ≥ rho0 at the first measurement) is
    #: accepted and ends before its first voltage, status ``infeasible`` (as in ``heli run``)
    variant: config_mod.LawName = Variant.PPC  #: a built-in law, or an allowed installed plug-in
    duration_s: Annotated[float, Field(gt=0, le=MAX_DURATION_S, allow_inf_nan=False)] = (
        config_mod.RunConfig().duration_s
    )
    reference: ReferenceConfig | None = None
    #: [pitch, yaw, pitch rate, yaw rate]; angles within the run's envelope and rates within
    #: :data:`~heli_service.run.safety.MAX_RATE_RAD_S`, checked with the run's config
    x0: tuple[Finite, Finite, Finite, Finite] | None = None
    seed: Annotated[int, Field(ge=0, lt=MAX_SEED)] | None = None
    #: a word for the recording's name, ``<run id>-<label>.rrd`` (letters, digits, ``_.-``)
    label: Annotated[str, Field(pattern=config_mod.LABEL_PATTERN)] | None = None
    #: dotted config keys (``controller.k1``): which, :data:`heli_service.service.runs.REMOTE_KEYS`
    overrides: dict[str, Any] = {}
    #: run only while the liveliness token ``heli/<rig>/alive/operator/<operator>`` lives
    #: and the operator renews the run's lease (``lease`` with ``operator_secret``) at least
    #: every :data:`LEASE_S`: either gone (the operator's client closed, crashed or lost its
    #: link) and the run e-stops. The secret travels only in the operator's own queries, so a
    #: session that declares the same token cannot keep the run alive.
    operator: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] | None = None
    operator_secret: Annotated[str, Field(pattern=r"^[0-9a-f]{32,128}$")] | None = None

    @model_validator(mode="after")
    def _attached_with_secret(self) -> StartRequest:
        if (self.operator is None) != (self.operator_secret is None):
            raise ValueError(
                "'operator' and 'operator_secret' go together: an attached start names both"
                " (heli cmd start --attach does)"
            )
        return self


def check_body_size(size: int, limit: int, key: str) -> None:
    """Refuse a request body over ``limit`` bytes before anything reads it."""
    if size > limit:
        raise RequestError(
            f"request body of {size} bytes on {key} exceeds the limit of {limit} bytes "
            "(service.max_body_bytes)"
        )


def parse_body(payload: bytes | None, model: type[Body]) -> Body:
    """JSON bytes → a validated request, or a RequestError naming what is wrong.

    Strict JSON validation: numbers must be JSON numbers (not ``true``, not strings), no
    NaN or inf where the field forbids it; a body nested deeper than the parser's limit
    (200) or with an integer beyond 4300 digits is refused as unreadable.
    """
    text = b"" if payload is None else payload
    if not text.strip():
        text = b"{}"
    try:
        return model.model_validate_json(text, strict=True)
    except ValidationError as exc:
        first = exc.errors()[0]
        if first["type"] == "json_invalid":
            why = first["ctx"]["error"]  # the parser's own words: where, and what
            raise RequestError(f"request body cannot be read as JSON ({why})") from None
        if first["type"] == "model_type" and not first["loc"]:
            raise RequestError("request body must be a JSON object") from None
        raise RequestError(config_mod.describe(exc, noun="field")) from None


#: The body of ``cmd/reference``: a reference config, checked like ``[reference]``.
ReferenceRequest = ReferenceConfig

#: an attached run e-stops when its operator has not renewed its lease for this long [s]
LEASE_S = 1.0
#: how often an attached operator renews it [s]: five renewals per lease, so that a client
#: held off its core for a VM's slice (~0.1 s) does not lose its run
RENEW_EVERY_S = 0.2


class LeaseRequest(_Request):
    """Body of ``lease``: the secret the attached start was made with."""

    secret: Annotated[str, Field(pattern=r"^[0-9a-f]{32,128}$")]


# -- replies --------------------------------------------------------------------------------
def error_body(message: str) -> str:
    """The payload of an error reply: ``{"error": message}``."""
    return json.dumps({"error": message})


def error_message(text: str) -> str:
    """The message of an error reply (the text itself if it is not one)."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return text
    return str(data["error"]) if isinstance(data, dict) and "error" in data else text


@dataclass(frozen=True, slots=True)
class LastRun(RunSummary):
    """How the service's last run ended: its :class:`~heli_service.run.result.RunSummary`
    and the service's loop statistics."""

    loop: Mapping[str, float | int] = field(default_factory=dict)  #: lateness, put cost

    @classmethod
    def of(cls, summary: RunSummary, loop: Mapping[str, float | int]) -> LastRun:
        """``summary`` with the service's ``loop`` statistics."""
        mine = {f.name: getattr(summary, f.name) for f in fields(RunSummary)}
        return cls(**mine, loop=dict(loop))

    def to_json(self) -> dict[str, Any]:
        """:meth:`RunSummary.to_json` and ``loop``."""
        return json_safe({**RunSummary.to_json(self), "loop": dict(self.loop)})

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LastRun:
        """The inverse of :meth:`to_json`."""
        return cls.of(RunSummary.from_json(data), dict(data.get("loop") or {}))


def last_run_body(last: LastRun | None) -> dict[str, Any]:
    """``{last_run: ...}``: how a run ended, as the replies (and ``cmd start --attach``) show it."""
    return {"last_run": None if last is None else last.to_json()}


def _last_run(data: Mapping[str, Any]) -> LastRun | None:
    last = data.get("last_run")
    return None if last is None else LastRun.from_json(last)


@dataclass(frozen=True)
class Started:
    """Reply to ``start``: the run's id, its recording and its duration."""

    run_id: str
    recording: str
    duration_s: float

    def to_json(self) -> dict[str, Any]:
        """``{started: <run id>, recording, duration_s}``."""
        return {"started": self.run_id, "recording": self.recording, "duration_s": self.duration_s}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Started:
        """The inverse of :meth:`to_json`."""
        return cls(str(data["started"]), str(data["recording"]), float(data["duration_s"]))


@dataclass(frozen=True)
class Stopped:
    """Reply to ``stop`` and ``estop``: how the run ended, when it ended (recording closed)
    within :data:`STOP_ANSWER_S`; else ``last_run`` is None, the rig's state is ``stopping``
    and ``status`` tells the outcome once the recording is closed."""

    run_id: str
    last_run: LastRun | None
    estop: bool = False

    @property
    def _verb(self) -> str:
        return str(Status.ESTOPPED if self.estop else Status.STOPPED)

    def to_json(self) -> dict[str, Any]:
        """``{stopped: <run id>, last_run}`` (``estopped`` for an e-stop)."""
        return {self._verb: self.run_id, **last_run_body(self.last_run)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Stopped:
        """The inverse of :meth:`to_json`."""
        estop = str(Status.ESTOPPED) in data
        run_id = data[str(Status.ESTOPPED if estop else Status.STOPPED)]
        return cls(str(run_id), _last_run(data), estop)


@dataclass(frozen=True)
class ReferenceSet:
    """Reply to ``reference``: the reference the run follows from its next sample."""

    reference: ReferenceConfig

    def to_json(self) -> dict[str, Any]:
        """``{reference: {...}}``."""
        return {"reference": self.reference.model_dump()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ReferenceSet:
        """The inverse of :meth:`to_json`."""
        return cls(ReferenceConfig.model_validate(data["reference"]))


@dataclass(frozen=True)
class RunStatus:
    """The run in progress, as ``status`` reports it."""

    run_id: str
    elapsed_s: float
    samples: int
    duration_s: float
    recording: str
    operator: str | None  #: None: the run belongs to the service
    loop: dict[str, float | int] = field(default_factory=dict)


@dataclass(frozen=True)
class StatusReply:
    """Reply to ``status``: the service's state, its run if any, and its last run."""

    rig: str
    state: ServiceState
    last_run: LastRun | None
    run: RunStatus | None = None

    def to_json(self) -> dict[str, Any]:
        """``{rig, state, last_run}`` and, during a run, the :class:`RunStatus` fields."""
        body: dict[str, Any] = {
            "rig": self.rig,
            "state": str(self.state),
            **last_run_body(self.last_run),
        }
        if self.run is not None:
            run = self.run
            body.update(
                run_id=run.run_id,
                elapsed_s=run.elapsed_s,
                samples=run.samples,
                duration_s=run.duration_s,
                recording=run.recording,
                operator=run.operator,
                loop=dict(run.loop),
            )
        return json_safe(body)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> StatusReply:
        """The inverse of :meth:`to_json`."""
        run = None
        if data.get("run_id"):
            run = RunStatus(
                str(data["run_id"]),
                float(data.get("elapsed_s") or 0.0),
                int(data.get("samples") or 0),
                float(data["duration_s"]),
                str(data["recording"]),
                data.get("operator"),
                dict(data.get("loop") or {}),
            )
        return cls(str(data["rig"]), ServiceState(data["state"]), _last_run(data), run)


@dataclass(frozen=True)
class LeaseRenewed:
    """Reply to ``lease``: the run whose lease was renewed, for how long."""

    run_id: str
    lease_s: float = LEASE_S

    def to_json(self) -> dict[str, Any]:
        """``{lease: <run id>, lease_s}``."""
        return {"lease": self.run_id, "lease_s": self.lease_s}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LeaseRenewed:
        """The inverse of :meth:`to_json`."""
        return cls(str(data["lease"]), float(data["lease_s"]))


Reply = Started | Stopped | ReferenceSet | StatusReply | LeaseRenewed

#: The reply type of each op (what a client parses an ``ok`` reply as).
REPLIES: dict[Op, Callable[[Mapping[str, Any]], Reply]] = {
    Op.START: Started.from_json,
    Op.STOP: Stopped.from_json,
    Op.ESTOP: Stopped.from_json,
    Op.STATUS: StatusReply.from_json,
    Op.REFERENCE: ReferenceSet.from_json,
    Op.LEASE: LeaseRenewed.from_json,
}


# -- events ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class EventMessage:
    """An event on ``heli/<rig>/event/<kind>``: the run's id, the event, its data inline."""

    run_id: str
    event: Event

    def to_json(self) -> dict[str, Any]:
        """``{run_id, step, time_s, kind, message, <data fields>}`` (JSON-safe)."""
        body = {"run_id": self.run_id, **self.event.to_json()}
        data = body.pop("data")
        body.update({k: v for k, v in data.items() if k not in body})
        return json_safe(body)

    @classmethod
    def from_json(cls, body: Mapping[str, Any]) -> EventMessage:
        """The inverse of :meth:`to_json` (ValueError for an unknown kind)."""
        fields = ("run_id", "step", "time_s", "kind", "message")
        data = {k: v for k, v in body.items() if k not in fields}
        return cls(str(body["run_id"]), Event.from_json({**body, "data": data}))
