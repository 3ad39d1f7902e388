"""The service's protocol types: each reply and event survives JSON both ways, with the
field names on the wire that clients (and other languages) rely on. Not the serial
protocol: that is tests/test_protocol.py."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest

from heli_service.config import MAX_MOVES, ReferenceConfig
from heli_service.run.result import Event, RunSummary
from heli_service.schema import EventKind, PlantKind, Status
from heli_service.service.protocol import (
    OPS,
    REPLIES,
    EventMessage,
    LastRun,
    Op,
    ReferenceRequest,
    ReferenceSet,
    RequestError,
    RunStatus,
    ServiceState,
    Started,
    StartRequest,
    StatusReply,
    Stopped,
    alive_key,
    check_body_size,
    cmd_key,
    error_body,
    error_message,
    event_key,
    operator_key,
    parse_body,
    schema_key,
    state_key,
)
from heli_service.service.runs import remote_overrides

LAST = LastRun(
    run_id="20261214T040000Z-ppc-abc123",
    status=Status.COMPLETED,
    samples=1000,
    deadline_misses=2,
    wall_s=1.002,
    recording="recordings/x.rrd",
    metrics={"pitch": {"iae": 0.25, "violations": 0.0}},
    loop={"samples": 1000, "lateness_p99_s": 4e-5, "put_max_s": 1e-5},
)


def through_json(body: dict) -> dict:
    return json.loads(json.dumps(body, allow_nan=False))


def test_keys_on_the_wire():
    assert state_key("rig1") == "heli/rig1/state"
    assert event_key("rig1", EventKind.RUN_STOPPED) == "heli/rig1/event/run_stopped"
    assert cmd_key("rig1", Op.ESTOP) == "heli/rig1/cmd/estop"
    assert cmd_key("rig1", "*") == "heli/rig1/cmd/*"
    assert schema_key("rig1") == "heli/rig1/schema/state"
    assert alive_key("rig1") == "heli/rig1/alive/service"
    assert operator_key("rig1", "host-1") == "heli/rig1/alive/operator/host-1"


def test_ops_and_states():
    assert OPS == ("start", "stop", "estop", "status", "reference", "lease")
    assert set(REPLIES) == set(Op)
    assert [str(s) for s in ServiceState] == ["idle", "starting", "running", "stopping"]
    assert Op.parse("estop") is Op.ESTOP
    with pytest.raises(RequestError) as refused:
        Op.parse("launch")
    assert str(refused.value) == (
        "unknown command 'launch'; commands: start, stop, estop, status, reference, lease"
    )


def test_last_run_round_trip_and_fields():
    body = through_json(LAST.to_json())
    assert set(body) == {
        "run_id",
        "status",
        "reason",
        "samples",
        "deadline_misses",
        "wall_s",
        "recording",
        "outcome",
        "metrics",
        "units",
        "loop",
    }
    assert body["status"] == "completed"
    assert LastRun.from_json(body) == LAST
    summary = RunSummary.from_json(body)  # RunResult.summary()'s type
    assert LastRun.of(summary, LAST.loop) == LAST
    endless = replace(LAST, metrics={"pitch": {"settling_time_s": math.inf}})
    assert through_json(endless.to_json())["metrics"]["pitch"]["settling_time_s"] is None


def test_replies_round_trip_with_their_wire_names():
    started = Started("run-1", "recordings/run-1.rrd", 20.0)
    assert through_json(started.to_json()) == {
        "started": "run-1",
        "recording": "recordings/run-1.rrd",
        "duration_s": 20.0,
    }
    assert REPLIES[Op.START](through_json(started.to_json())) == started
    for estop, name in ((False, "stopped"), (True, "estopped")):
        stopped = Stopped(LAST.run_id, LAST, estop)
        body = through_json(stopped.to_json())
        assert set(body) == {name, "last_run"} and body[name] == LAST.run_id
        assert Stopped.from_json(body) == stopped
    assert Stopped.from_json({"stopped": "x", "last_run": None}).last_run is None
    ref = ReferenceSet(ReferenceConfig(kind="hold", pitch_offset=0.1))
    body = through_json(ref.to_json())
    assert body["reference"]["kind"] == "hold" and body["reference"]["pitch_offset"] == 0.1
    assert ReferenceSet.from_json(body) == ref


def test_status_round_trips_idle_and_running():
    idle = StatusReply("rig1", ServiceState.IDLE, None)
    assert through_json(idle.to_json()) == {"rig": "rig1", "state": "idle", "last_run": None}
    assert StatusReply.from_json(idle.to_json()) == idle
    running = StatusReply(
        "rig1",
        ServiceState.RUNNING,
        LAST,
        RunStatus("run-2", 1.5, 1500, 20.0, "recordings/run-2.rrd", "host-1", {"samples": 1500}),
    )
    body = through_json(running.to_json())
    assert body["state"] == "running" and body["run_id"] == "run-2" and body["samples"] == 1500
    assert body["operator"] == "host-1" and body["loop"] == {"samples": 1500}
    assert body["last_run"]["run_id"] == LAST.run_id
    assert StatusReply.from_json(body) == running


def test_status_is_json_safe():
    odd = StatusReply(
        "rig1",
        ServiceState.STARTING,
        None,
        RunStatus("run-3", 0.0, 0, 20.0, "r.rrd", None, {"lateness_max_s": math.inf}),
    )
    assert through_json(odd.to_json())["loop"] == {"lateness_max_s": None}


def test_events_carry_their_data_inline_and_round_trip():
    event = Event(
        12, 0.012, EventKind.FUNNEL, "pitch reached the funnel", {"axis": "pitch", "psi": 0.99}
    )
    message = EventMessage("run-4", event)
    body = through_json(message.to_json())
    assert body == {
        "run_id": "run-4",
        "step": 12,
        "time_s": 0.012,
        "kind": "funnel",
        "message": "pitch reached the funnel",
        "axis": "pitch",
        "psi": 0.99,
    }
    assert EventMessage.from_json(body) == message
    with pytest.raises(ValueError):
        EventMessage.from_json({**body, "kind": "weather"})


def test_error_bodies():
    assert json.loads(error_body("no run in progress")) == {"error": "no run in progress"}
    assert error_message(error_body("no run in progress")) == "no run in progress"
    assert error_message("plain text") == "plain text"
    assert error_message("[1]") == "[1]"


def test_parse_body_gives_one_line_errors():
    assert parse_body(None, StartRequest) == StartRequest()
    assert parse_body(b"  ", StartRequest) == StartRequest()
    assert parse_body(b'{"duration_s": 2}', StartRequest).duration_s == 2.0
    for payload, needle in (
        (b"[1]", "request body must be a JSON object"),
        (b"{", "request body cannot be read as JSON"),
        (b'{"plant": "moon"}', "'plant'"),
        (b'{"operator": "a/b"}', "'operator'"),
    ):
        with pytest.raises(RequestError) as refused:
            parse_body(payload, StartRequest)
        assert needle in str(refused.value) and "\n" not in str(refused.value)


def test_parse_body_is_strict_and_never_lets_a_parser_error_through():
    deep = b'{"overrides": ' + b"[" * 1000 + b"]" * 1000 + b"}"
    for payload, needle in (
        (b'{"duration_s": true}', "'duration_s': input should be a valid number (got True)"),
        (b'{"duration_s": "2"}', "'duration_s'"),
        (b'{"seed": 4294967296}', "'seed': input should be less than 4294967296"),
        (
            b'{"seed": 1' + b"0" * 5000 + b"}",
            "request body cannot be read as JSON (number out of range",
        ),
        (b'{"seed": 1' + b"0" * 4000 + b"}", "(got 1000000000"),
        (deep, "request body cannot be read as JSON (recursion limit exceeded"),
        (b"[" * 100_000, "request body cannot be read as JSON (recursion limit exceeded"),
        (b'{"x0": [0, 0, NaN, 0]}', "'x0'"),
    ):
        with pytest.raises(RequestError) as refused:
            parse_body(payload, StartRequest)
        message = str(refused.value)
        assert needle in message and "\n" not in message and len(message) < 200, message
    assert parse_body(b'{"duration_s": 2, "x0": [0, 0, 1, 2]}', StartRequest).x0 == (0, 0, 1, 2)


def test_a_start_names_a_law():
    """Any built-in law, or a name a plug-in may have (the service then refuses one its
    ``[service] laws`` does not allow: test_service); nothing else."""
    for variant in ("ppc", "no_ppc", "classic_ppc", "lqr_i", "pid", "smc"):
        body = json.dumps({"variant": variant}).encode()
        assert parse_body(body, StartRequest).variant == variant
    for bad in ('"Global-PPC"', '"os:system"', "3", '""'):
        with pytest.raises(RequestError, match="'variant'"):
            parse_body(b'{"variant": %s}' % bad.encode(), StartRequest)


def test_unset_keys_are_type_checked_as_the_values_they_take():
    """u_max and the classic funnel's ρ∞ and l are unset (derived) by default; a remote value
    for them is still strictly a number."""
    for key, value in (
        ("controller.u_max", ["8", "8"]),
        ("controller.u_max", [True, 8]),
        ("controller.classic.rho_inf", "0.1"),
        ("controller.classic.decay", True),
    ):
        with pytest.raises(RequestError, match=f"override '{key}': .* is not of the key's type"):
            remote_overrides({key: value}, PlantKind.SIM)
    ok = {"controller.u_max": [8, 8.5], "controller.classic.rho_inf": 0.1}
    assert remote_overrides(ok, PlantKind.SIM) == ok


def test_remote_overrides_are_flattened_and_checked_by_key():
    flat = remote_overrides(
        {"controller": {"k1": [1, 2], "model": {"m": 1.1}}, "plant.params.m": 1.2}, PlantKind.SIM
    )
    assert flat == {"controller.k1": [1, 2], "controller.model.m": 1.1, "plant.params.m": 1.2}
    assert remote_overrides({"safety.pitch_limit_rad": 0.1}, PlantKind.SERIAL) == {
        "safety.pitch_limit_rad": 0.1
    }
    for overrides, plant, needle in (
        ({"run": {"duration_s": 5}}, PlantKind.SIM, "override 'run.duration_s' may not be set"),
        ({"plant.scale.m": 2}, PlantKind.QUANSER, "'plant.scale.m' is for the simulator only"),
        ({"controller.nodes": 2.5}, PlantKind.SIM, None),  # the config's validation says why
        ({"controller.nodes": False}, PlantKind.SIM, "override 'controller.nodes': false is not"),
    ):
        if needle is None:
            remote_overrides(overrides, plant)
            continue
        with pytest.raises(RequestError) as refused:
            remote_overrides(overrides, plant)
        assert needle in str(refused.value)


def test_a_body_over_the_limit_is_refused_naming_the_limit_and_the_key():
    check_body_size(8192, 8192, "heli/rig1/cmd/start")
    with pytest.raises(RequestError) as refused:
        check_body_size(8193, 8192, "heli/rig1/cmd/start")
    assert str(refused.value) == (
        "request body of 8193 bytes on heli/rig1/cmd/start exceeds the limit of 8192 bytes "
        "(service.max_body_bytes)"
    )


def test_a_steps_reference_has_at_most_max_moves():
    moves = {"kind": "steps", "times_s": [1.0] * MAX_MOVES, "pitch": [0.1] * MAX_MOVES}
    moves["yaw"] = [0.2] * MAX_MOVES
    assert len(parse_body(json.dumps(moves).encode(), ReferenceRequest).times_s) == MAX_MOVES
    more = {key: value * 2 if isinstance(value, list) else value for key, value in moves.items()}
    with pytest.raises(RequestError, match="^'times_s': list should have at most 64 items"):
        parse_body(json.dumps(more).encode(), ReferenceRequest)
