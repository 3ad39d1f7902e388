"""What ``heli serve`` and its clients share (DESIGN §5): keys, requests, the state layout.

Keys, for a rig id ``<rig>``::

    heli/<rig>/state            every control sample, binary (layout below)
    heli/<rig>/event/<kind>     JSON: run_started, run_stopped, funnel, saturation, fault, estop
    heli/<rig>/cmd/<op>         queryables of the service: start, stop, estop, status, reference
    heli/<rig>/schema/state     queryable: the state layout as JSON
    heli/<rig>/alive/service    liveliness token of the service
    heli/<rig>/alive/operator/<id>  liveliness token of an attached operator (``cmd start --attach``)

State layout ``heli.state.v2``: one little-endian C struct per sample, ``struct`` format
:data:`STATE_STRUCT` (an unsigned 64-bit ``step`` then float64s), fields in the order of
:data:`STATE_FIELDS`, units as in :mod:`heli_service.run.schema`. The encoding of every sample
is ``application/octet-stream;heli.state.v2`` and its attachment is the run id (UTF-8), so a
subscriber in any language can decode it: 8 + 8·(n−1) bytes, no padding.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Mapping
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from heli_service import config as config_mod
from heli_service.config import ReferenceConfig
from heli_service.errors import ConfigError, HeliError
from heli_service.run.schema import NAMES, PlantKind, Variant

SCHEMA_NAME = "heli.state.v2"  #: v2: axis suffixes _pitch / _yaw throughout (v_p → v_pitch)
#: Every signal but ``period_s`` (a subscriber measures its own arrival times).
STATE_FIELDS: tuple[str, ...] = tuple(name for name in NAMES if name != "period_s")
STATE_STRUCT = "<Q" + "d" * (len(STATE_FIELDS) - 1)
STATE_SIZE = struct.calcsize(STATE_STRUCT)
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_RIG = "rig1"

OPS = ("start", "stop", "estop", "status", "reference")
MAX_DURATION_S = 3600.0


def schema() -> dict[str, Any]:
    """The served description of the state layout."""
    return {"name": SCHEMA_NAME, "struct": STATE_STRUCT, "fields": list(STATE_FIELDS)}


def state_key(rig: str) -> str:
    """Key of the per-sample state."""
    return f"heli/{rig}/state"


def event_key(rig: str, kind: str) -> str:
    """Key of one kind of event."""
    return f"heli/{rig}/event/{kind}"


def cmd_key(rig: str, op: str) -> str:
    """Key of one operator command (a queryable)."""
    return f"heli/{rig}/cmd/{op}"


def schema_key(rig: str) -> str:
    """Key of the served state layout."""
    return f"heli/{rig}/schema/state"


def alive_key(rig: str, service: str = "service") -> str:
    """Key of a liveliness token."""
    return f"heli/{rig}/alive/{service}"


def decode_state(payload: bytes, layout: Mapping[str, Any] | None = None) -> dict[str, float]:
    """One sample as ``{field: value}``, decoded with ``layout`` (the served schema)."""
    layout = layout or schema()
    values = struct.unpack(layout["struct"], payload)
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
    """Body of ``cmd/start``; everything optional but checked."""

    plant: PlantKind = PlantKind.SIM  #: hardware as configured for the rig
    variant: Variant = Variant.PPC
    duration_s: Annotated[float, Field(gt=0, le=MAX_DURATION_S, allow_inf_nan=False)] = 20.0
    reference: ReferenceConfig | None = None
    x0: tuple[float, float, float, float] | None = None
    seed: Annotated[int, Field(ge=0)] | None = None
    overrides: dict[str, Any] = {}  #: any config key, dotted (``controller.k1``)
    #: run only while the liveliness token ``heli/<rig>/alive/operator/<operator>`` lives:
    #: when it goes (the operator's client closed, crashed or lost its link) the run e-stops
    operator: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] | None = None


def parse_body(payload: bytes | None, model: type[Body]) -> Body:
    """JSON bytes → a validated request, or a RequestError naming what is wrong."""
    text = b"" if payload is None else payload
    if not text.strip():
        data: Any = {}
    else:
        try:
            data = json.loads(text)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RequestError(f"request body is not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise RequestError("request body must be a JSON object")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise RequestError(config_mod.describe(exc, noun="field")) from None
