"""``heli serve`` in its own process, talked to over real Zenoh sessions on 127.0.0.1.

Every session here is a client of the service's endpoint with multicast scouting off, every
wait is bounded, every session is closed.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import struct
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import zenoh
from conftest import ROOT, UNSAFE, Emulator, Lines, free_port, heli, heli_exe

from heli_service.record.readback import read_run
from heli_service.schema import EventKind
from heli_service.service.protocol import STATE_FIELDS

SECURE = ROOT / "config" / "zenoh" / "service-secure.json5"
RELAXED = ROOT / "tests" / "data" / "relaxed.toml"  # deadline misses are not under test here
PASSWORDS = {"monitor": "change-me-monitor", "operator": "change-me-operator"}


class Server:
    """``heli serve`` as an operator starts it; stopped with SIGTERM."""

    def __init__(
        self,
        recordings: Path,
        extra: list[str] = (),
        cwd: Path | None = None,
        endpoint: str | None = None,
        env: dict[str, str] | None = None,
    ) -> None:
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.recordings = recordings
        self.proc = subprocess.Popen(
            [
                heli_exe(),
                "serve",
                "--listen",
                self.endpoint,
                "--recordings",
                str(recordings),
                "--config",
                str(RELAXED),
                *extra,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=cwd,
            env=env,
        )
        line = self.proc.stdout.readline()
        assert line.startswith("heli serve:"), line + self.proc.stderr.read()

    def stop(self, timeout: float = 5.0) -> tuple[int, float]:
        started = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(5)
        return code, time.monotonic() - started


@pytest.fixture()
def server(tmp_path):
    srv = Server(tmp_path / "recordings")
    yield srv
    if srv.proc.poll() is None:
        code, _ = srv.stop()
        assert code == 0, srv.proc.stderr.read()


@pytest.fixture(scope="module")
def refusing_server(tmp_path_factory):
    """One service for the tests that only send what it refuses or reads (no run starts):
    it must still be idle and answering after each of them, and exit 0 after all."""
    srv = Server(tmp_path_factory.mktemp("refusing") / "recordings")
    yield srv
    code, _ = srv.stop()
    assert code == 0, srv.proc.stderr.read()


@contextmanager
def client(endpoint: str, user: str | None = None, password: str | None = None):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if user:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    session = zenoh.open(conf)
    try:
        yield session
    finally:
        session.close()


def ask(session, op: str, body=None, timeout: float = 5.0, rig: str = "rig1"):
    """(ok JSON or None, error text or None); (None, None) when nobody answered."""
    payload = body if isinstance(body, bytes) or body is None else json.dumps(body)
    for reply in session.get(f"heli/{rig}/cmd/{op}", payload=payload, timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_string()), None
        return None, json.loads(reply.err.payload.to_string())["error"]
    return None, None


def wait_idle(session, timeout: float = 30.0, rig: str = "rig1") -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status, _ = ask(session, "status", rig=rig)
        if status and status["state"] == "idle" and status["last_run"]:
            return status
        time.sleep(0.1)
    raise AssertionError("the run did not end in time")


def test_subscriber_in_another_process_gets_every_sample(server):
    """2 s at 1 kHz: `heli monitor --json` (another process) decodes ≥ 99.5 % of the samples."""
    monitor = subprocess.Popen(
        [
            heli_exe(),
            "monitor",
            "--connect",
            server.endpoint,
            "--json",
            "--count",
            "2000",
            "--timeout",
            "5",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert monitor.stderr.readline().startswith("monitor: subscribed"), monitor.stderr.read()
        with client(server.endpoint) as s:
            started, err = ask(s, "start", {"duration_s": 2.0})
            assert err is None, err
            out, errs = monitor.communicate(timeout=30)
            status = wait_idle(s)
    finally:
        if monitor.poll() is None:
            monitor.kill()
            monitor.wait(5)
    samples = [json.loads(line) for line in out.splitlines()]
    assert len(samples) >= 0.995 * 2000, (len(samples), errs)
    assert {s["run_id"] for s in samples} == {started["started"]}
    steps = [int(s["step"]) for s in samples]
    assert steps == sorted(steps) and steps[-1] == 1999
    assert set(STATE_FIELDS) <= set(samples[0])
    assert samples[0]["pitch"] == pytest.approx(0.2) and samples[0]["bound_pitch"] is None
    last = status["last_run"]
    assert last["status"] == "completed" and last["samples"] == 2000
    run = read_run(last["recording"])
    assert len(run.samples) == 2000 and run.result.status == "completed"


def test_schema_and_liveliness(refusing_server):
    with client(refusing_server.endpoint) as s:
        replies = list(s.get("heli/rig1/schema/state", timeout=5))
        layout = json.loads(replies[0].ok.payload.to_string())
        assert layout["name"] == "heli.state.v6" and layout["fields"] == list(STATE_FIELDS)
        assert struct.calcsize(layout["struct"]) == 8 * len(layout["fields"])
        alive = [str(r.ok.key_expr) for r in s.liveliness().get("heli/*/alive/**", timeout=5)]
        assert alive == ["heli/rig1/alive/service"]


def test_estop_zeroes_the_next_voltage_and_ends_the_run(server):
    fmt = "<Q" + "d" * (len(STATE_FIELDS) - 1)
    with client(server.endpoint) as s:
        sub = s.declare_subscriber("heli/rig1/state", zenoh.handlers.FifoChannel(100_000))
        ev_sub = s.declare_subscriber("heli/rig1/event/*", zenoh.handlers.FifoChannel(1000))
        try:
            _, err = ask(s, "start", {"duration_s": 10.0})
            assert err is None
            deadline = time.monotonic() + 10
            while ask(s, "status")[0].get("samples", 0) < 1000 and time.monotonic() < deadline:
                time.sleep(0.05)
            reply, err = ask(s, "estop", timeout=10)
            assert err is None and reply["last_run"]["status"] == "estopped"
            events = []
            deadline = time.monotonic() + 5
            while (
                not any(e["kind"] == "run_stopped" for e in events) and time.monotonic() < deadline
            ):
                event = ev_sub.try_recv()
                if event is None:
                    time.sleep(0.01)
                else:
                    events.append(json.loads(event.payload.to_string()))
            rows = []
            while (sample := sub.try_recv()) is not None:
                rows.append(struct.unpack(fmt, sample.payload.to_bytes()))
        finally:
            sub.undeclare()
            ev_sub.undeclare()
    u_p, u_y = STATE_FIELDS.index("u_pitch"), STATE_FIELDS.index("u_yaw")
    assert 1000 <= len(rows) < 10_000
    assert rows[-1][u_p] == 0.0 and rows[-1][u_y] == 0.0  # the e-stop sample applied 0 V
    assert rows[-2][u_p] != 0.0  # ... and the one before was still flying
    kinds = [e["kind"] for e in events]
    assert "estop" in kinds and kinds[-1] == "run_stopped"


@pytest.mark.parametrize(
    "body, needle",
    [
        ({"duration_s": 2.0, "colour": "red"}, "unknown field 'colour'"),
        ({"duration_s": "long"}, "'duration_s'"),
        ({"duration_s": -1}, "'duration_s'"),
        ({"duration_s": 1e9}, "'duration_s'"),
        ({"variant": "Maybe!"}, "'variant'"),
        ({"variant": "maybe"}, "law 'maybe' is not allowed on this service"),
        ({"reference": {"kind": "sine", "pitch_amplitude": 2.0}}, "reference reaches pitch"),
        ({"x0": [0, 0]}, "'x0'"),
        ({"overrides": {"plant.params.m": -1}}, "'plant.params.m'"),
        (b"\xff\x00not json", "cannot be read as JSON"),
        (b"[1, 2]", "JSON object"),
        ({"duration_s": True}, "'duration_s': input should be a valid number (got True)"),
        ({"duration_s": 1e-300}, "shorter than one sample period"),
        ({"x0": [0, 0, 1e308, 0]}, "initial pitch rate 1e+308 rad/s is beyond"),
        (
            b'{"overrides": ' + b"[" * 1000 + b"]" * 1000 + b"}",
            "cannot be read as JSON (recursion limit exceeded",
        ),
        (b'{"seed": ' + b"7" * 5000 + b"}", "cannot be read as JSON (number out of range"),
        ({"overrides": {"recording.dir": "/"}}, "override 'recording.dir' may not be set"),
    ],
)
def test_bad_start_bodies_get_error_replies_and_the_service_keeps_serving(
    refusing_server, body, needle
):
    with client(refusing_server.endpoint) as s:
        ok, err = ask(s, "start", body)
        assert ok is None and err is not None and needle in err, err
        assert "internal error" not in err and "\n" not in err
        status, err = ask(s, "status")
        assert err is None and status["state"] == "idle"


def test_unsafe_overrides_are_refused_and_a_tightening_holds(server):
    """The issue's reproduction is refused with one line; a tighter start runs within it."""
    with client(server.endpoint) as s:
        ok, err = ask(s, "start", {"overrides": UNSAFE})
        assert ok is None and err.startswith("override 'safety.pitch_limit_rad' loosens"), err
        for key, value in UNSAFE.items():
            _, err = ask(s, "start", {"overrides": {key: value}})
            assert err.startswith(f"override '{key}' loosens the service's limit"), err
        tight = {"plant.limits.pitch_v": [-8, 8], "controller.u_max": [8, 8]}
        ok, err = ask(s, "start", {"duration_s": 1.0, "x0": [0.5, 0, 0, 0], "overrides": tight})
        assert err is None, err
        last = wait_idle(s)["last_run"]
    assert last["status"] == "completed", last
    applied = read_run(last["recording"]).column("u_pitch")
    assert 7.9 < abs(applied).max() <= 8.0  # saturated at the tightened limit, never beyond


def test_an_oversized_body_is_refused_unread_and_the_service_keeps_serving(tmp_path):
    small = tmp_path / "small.toml"
    small.write_text(RELAXED.read_text() + "\n[service]\nmax_body_bytes = 1024\n")
    srv = Server(tmp_path / "rec", ["--config", str(small)])
    try:
        with client(srv.endpoint) as s:
            for op, size in (("status", 1025), ("start", 1 << 20), ("reference", 100_000)):
                ok, err = ask(s, op, b" " * size, timeout=10)
                assert ok is None and err == (
                    f"request body of {size} bytes on heli/rig1/cmd/{op} exceeds the limit of "
                    "1024 bytes (service.max_body_bytes)"
                ), err
            ok, err = ask(s, "start", b'{"duration_s": 0.5}' + b" " * 1005)  # 1024: allowed
            assert err is None and ok["started"]
            assert wait_idle(s)["last_run"]["status"] == "completed"
    finally:
        code, _ = srv.stop()
    assert code == 0


def test_second_start_unknown_command_and_reference_limits(server):
    with client(server.endpoint) as s:
        _, err = ask(s, "start", {"duration_s": 3.0})
        assert err is None
        _, err = ask(s, "start", {"duration_s": 3.0})
        assert "a run is in progress" in err
        ok, err = ask(s, "reference", {"kind": "hold", "pitch_offset": 0.1})
        assert err is None and ok["reference"]["kind"] == "hold"
        _, err = ask(s, "reference", {"kind": "hold", "pitch_offset": 1.2})
        assert "reference reaches pitch" in err
        _, err = ask(s, "launch")
        assert "unknown command" in err
        deadline = time.monotonic() + 10
        while (status := ask(s, "status")[0])["state"] != "running" and time.monotonic() < deadline:
            assert status["state"] == "starting"  # the recorder process is coming up
            time.sleep(0.05)
        assert status["state"] == "running" and status["samples"] > 0
        assert status["loop"]["lateness_p99_s"] >= 0
        while ask(s, "status")[0]["samples"] < 1200 and time.monotonic() < deadline + 10:
            time.sleep(0.05)  # the blend into the hold (1 s from the run's start) is over
        ok, err = ask(s, "stop", timeout=10)
        assert err is None and ok["last_run"]["status"] == "stopped"
    run = read_run(ok["last_run"]["recording"])
    assert any(e.kind is EventKind.REFERENCE for e in run.events)
    pitch_ref = run.column("pitch_ref")
    assert pitch_ref[-1] == pytest.approx(0.1)


def test_a_new_reference_is_checked_against_the_running_runs_limits(server):
    """A start that narrows the envelope narrows what `reference` may ask for during the run."""
    with client(server.endpoint) as s:
        _, err = ask(s, "start", {"duration_s": 5.0, "overrides": {"safety.pitch_limit_rad": 0.3}})
        assert err is None
        _, err = ask(s, "reference", {"kind": "hold", "pitch_offset": 0.3})  # < 0.9 × 50°
        assert err == "reference reaches pitch 0.300 rad; the limit is 0.270 rad"
        ok, err = ask(s, "reference", {"kind": "hold", "pitch_offset": 0.25})
        assert err is None and ok["reference"]["pitch_offset"] == 0.25
        ok, err = ask(s, "stop", timeout=10)
        assert err is None
    assert ok["last_run"]["status"] == "stopped"


def test_a_start_into_a_read_only_recordings_folder_is_refused(read_only_folder):
    """Refused before "started", naming the service's option; the service keeps serving."""
    srv = Server(read_only_folder)
    try:
        with client(srv.endpoint) as s:
            _, err = ask(s, "start", {"duration_s": 1.0})
            assert err is not None and "\n" not in err
            assert "not writable" in err and "--recordings" in err, err
            status, _ = ask(s, "status")
            assert status["state"] == "idle" and status["last_run"] is None
    finally:
        code, _ = srv.stop()
    assert code == 0
    assert list(read_only_folder.iterdir()) == []


def test_a_reference_that_makes_the_loop_raise_ends_the_run_failed_everywhere(server):
    """The status, the recording and ``heli report`` agree: the run failed, and why."""
    with client(server.endpoint) as s:
        _, err = ask(s, "start", {"duration_s": 10.0})
        assert err is None
        wait_running(s)
        # valid as a config, but its smoothstep divides by zero once the loop evaluates it
        _, err = ask(s, "reference", {"kind": "steps", "transition_s": 1e-300})
        assert err is None
        last = wait_idle(s)["last_run"]
    assert last["status"] == "failed" and "ZeroDivisionError" in last["reason"], last
    assert last["samples"] > 0
    run = read_run(last["recording"])
    assert run.result.status == "failed" and "ZeroDivisionError" in run.result.reason
    assert len(run.samples) == last["samples"]


# -- the run's own process: the loop shares no GIL with the service --------------------------
RUN_MODULE = b"heli_service.service.run_process"


def run_processes(service_pid: int) -> list[int]:
    """The pids of ``service_pid``'s run processes (its children running RUN_MODULE)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError):
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == service_pid and RUN_MODULE in cmdline:
            found.append(int(entry.name))
    return found


def children_of(pid: int) -> list[int]:
    return [
        int(child)
        for task in Path(f"/proc/{pid}/task").iterdir()
        for child in (task / "children").read_text().split()
    ]


def thread_priorities(pid: int) -> list[int]:
    """The SCHED_FIFO priority of each thread of ``pid`` (0: normal scheduling)."""
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        rt_priority, policy = int(fields[37]), int(fields[38])  # stat fields 40 and 41
        found.append(rt_priority if policy == os.SCHED_FIFO else 0)
    return found


def test_a_run_is_in_a_process_of_its_own_whose_death_fails_only_that_run(server, cli_env):
    with client(server.endpoint) as s:
        _, err = ask(s, "start", {"duration_s": 30.0})
        assert err is None
        wait_running(s)
        (pid,) = run_processes(server.proc.pid)  # the spare was taken; the next comes after
        if os.geteuid() == 0:  # SCHED_FIFO granted (root, as CI)
            threads = thread_priorities(pid)
            assert threads.count(50) == 1, threads  # the loop
            assert threads.count(49) >= 3, threads  # its outbox, inbox and recorder feeder
            (recorder,) = children_of(pid)
            assert set(thread_priorities(recorder)) == {0}  # the recorder below them all
        os.kill(pid, signal.SIGKILL)
        last = wait_idle(s, timeout=5.0)["last_run"]
        assert last["status"] == "failed", last
        assert last["reason"] == "the run's process was killed (SIGKILL)", last
        assert last["samples"] > 500  # those the service heard of
        partial = Path(last["recording"])  # what its recorder kept, up to the last flush
        assert partial.name.endswith(".rrd.partial") and partial.exists(), last
        started, err = ask(s, "start", {"duration_s": 1.0})  # the service goes on serving
        assert err is None, err
        assert wait_idle(s)["last_run"]["status"] == "completed"
        assert pid not in run_processes(server.proc.pid)
    assert read_run(started["recording"]).result.status == "completed"
    done = heli("report", "--partial", str(partial), cwd=server.recordings.parent, env=cli_env)
    assert done.returncode == 0, done.stderr
    assert "the run did not end in this recording" in done.stdout


STEPS = {
    "kind": "steps",
    "times_s": [float(k) for k in range(64)],
    "pitch": [0.1] * 64,
    "yaw": [0.1] * 64,
}


def test_a_recorder_slow_to_start_delays_the_run_and_does_not_fail_it(tmp_path):
    """A busy machine can take seconds to start a run's recorder process (it imports rerun):
    the run waits for it (up to the recorder's own start timeout) and then runs; the service
    took a run's process quiet for 5 s before its first sample as wedged and failed the run
    (seen with the suite on both cores). The recorder here is held 6 s before it starts, by a
    sitecustomize that sleeps in that process only."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(
        "import sys, time\n"
        "if 'heli_service.record.process' in sys.orig_argv:\n"
        "    time.sleep(6.0)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(hook)}
    srv = Server(tmp_path / "recordings", env=env)
    try:
        with client(srv.endpoint) as s:
            started, err = ask(s, "start", {"duration_s": 0.5}, timeout=20)
            assert err is None, err
            last = wait_idle(s, timeout=40)["last_run"]
    finally:
        code, _ = srv.stop()
    assert last["status"] == "completed", last
    assert read_run(last["recording"]).samples.shape[0] == 500
    assert code == 0


def test_a_wedged_run_process_is_killed_and_the_service_keeps_answering(server):
    """SIGSTOP on the run's process: the service notices within its bound (samples stop
    coming), kills it and fails the run; references sent meanwhile are answered at once (the
    socket to the process is never waited on); stop, e-stop and status answer at once; the
    next start gets a fresh process. (Before: status said "running" forever, stop and e-stop
    waited 30 s, 49 references blocked the command thread.)"""
    with client(server.endpoint) as s:
        _, err = ask(s, "start", {"duration_s": 30.0})
        assert err is None
        wait_running(s)
        (pid,) = run_processes(server.proc.pid)
        os.kill(pid, signal.SIGSTOP)
        stopped_at = time.monotonic()
        try:
            took = []
            for _ in range(20):
                began = time.monotonic()
                ask(s, "reference", STEPS, timeout=5.0)
                took.append(time.monotonic() - began)
            assert max(took) < 1.0, took
            last = wait_idle(s, timeout=5.0)["last_run"]
            noticed = time.monotonic() - stopped_at
        finally:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        print(f"wedged run noticed within {noticed:.2f} s; reference replies max {max(took):.3f} s")
        assert last["status"] == "failed" and "stopped answering" in last["reason"], last
        assert noticed < 3.0
        deadline = time.monotonic() + 5.0
        while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not Path(f"/proc/{pid}").exists(), "the wedged process was killed"
        # e-stop and stop of a wedged run answer within the bound too
        _, err = ask(s, "start", {"duration_s": 30.0})
        assert err is None, err
        wait_running(s)
        (pid,) = run_processes(server.proc.pid)
        os.kill(pid, signal.SIGSTOP)
        began = time.monotonic()
        stopped, err = ask(s, "estop", timeout=10.0)
        assert err is None and time.monotonic() - began < 2.0, (stopped, err)
        assert wait_idle(s, timeout=5.0)["last_run"]["status"] == "failed"


def test_a_stopped_spare_process_is_not_given_a_run(server):
    with client(server.endpoint) as s:
        deadline = time.monotonic() + 10.0
        while not run_processes(server.proc.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        (spare,) = run_processes(server.proc.pid)
        os.kill(spare, signal.SIGSTOP)
        try:
            began = time.monotonic()
            _, err = ask(s, "start", {"duration_s": 0.5}, timeout=20.0)
            assert err is None, err
            assert wait_idle(s, timeout=20.0)["last_run"]["status"] == "completed"
            assert time.monotonic() - began < 15.0
        finally:
            try:
                os.kill(spare, signal.SIGCONT)
            except ProcessLookupError:
                pass


def test_sigterm_ends_the_service_with_a_wedged_run_and_a_gone_log_reader(tmp_path):
    """`heli serve | tee log` and Ctrl-C: the log's reader is gone and the run's process is
    stopped; the service still ends within its bound (SERVE_EXIT_S) and its port is free."""
    srv = Server(tmp_path / "rec")
    with client(srv.endpoint) as s:
        _, err = ask(s, "start", {"duration_s": 30.0})
        assert err is None
        wait_running(s)
        (pid,) = run_processes(srv.proc.pid)
    srv.proc.stdout.close()  # the reader of its log goes away
    os.kill(pid, signal.SIGSTOP)
    try:
        code, took = srv.stop(timeout=25.0)
    finally:
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
    print(f"heli serve ended {took:.2f} s after SIGTERM (exit {code})")
    assert code == 0 and took < 20.0, srv.proc.stderr.read()


def test_a_service_that_dies_estops_its_run_which_closes_its_recording(tmp_path):
    srv = Server(tmp_path / "rec")
    with client(srv.endpoint) as s:
        started, err = ask(s, "start", {"duration_s": 30.0})
        assert err is None
        wait_running(s)
        (pid,) = run_processes(srv.proc.pid)
    srv.proc.kill()  # no goodbye: the run's process sees its socket close
    srv.proc.wait(5)
    # closed under the name of how it ended
    recording = Path(started["recording"]).with_suffix(".estopped.rrd")
    deadline = time.monotonic() + 10.0
    while not recording.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert sorted(p.name for p in recording.parent.iterdir()) == [recording.name]
    run = read_run(recording)
    assert run.result.status == "estopped", run.result
    assert run.result.reason == "the service went away", run.result
    assert run.column("u_pitch")[-1] == 0.0 and run.column("u_yaw")[-1] == 0.0
    deadline = time.monotonic() + 5.0
    while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not Path(f"/proc/{pid}").exists(), "the run's process ended with its run"


# -- an attached operator: the run lives only as long as the operator's link ------------------
def attach(endpoint: str, *args: str, env=None) -> subprocess.Popen:
    return subprocess.Popen(
        [heli_exe(), "cmd", "start", "--attach", "--connect", endpoint, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def wait_running(session, samples: int = 500, timeout: float = 15.0, rig: str = "rig1") -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status, _ = ask(session, "status", rig=rig)
        if status["state"] == "running" and status["samples"] >= samples:
            return status
        time.sleep(0.05)
    raise AssertionError(f"no run reached {samples} samples: {status}")


def test_attached_operator_killed_the_run_estops(server):
    """SIGKILL on `heli cmd start --attach`: its link goes, its token with it, and the run
    e-stops with 0 V and an event, the recording whole."""
    operator = attach(server.endpoint, "--duration", "30")
    try:
        with client(server.endpoint) as s:
            running = wait_running(s)
            assert running["operator"]  # status shows who the run hangs on
            operator.kill()
            operator.wait(5)
            last = wait_idle(s, timeout=10)["last_run"]
    finally:
        if operator.poll() is None:
            operator.kill()
    assert last["run_id"] == running["run_id"] and last["status"] == "estopped"
    assert "operator link lost" in last["reason"]
    run = read_run(last["recording"])
    assert run.result.status == "estopped" and len(run.samples) < 30_000
    assert run.column("u_pitch")[-1] == 0.0 and run.column("u_yaw")[-1] == 0.0
    assert any("operator link lost" in e.message for e in run.events)


def test_a_session_holding_the_operators_token_cannot_keep_its_run_alive(server):
    """Another session declares the attached operator's liveliness token, then the operator's
    client dies: the run e-stops all the same, once its lease (renewed only with the secret
    the operator started it with) runs out (before: the spoofed token kept it running)."""
    operator = attach(server.endpoint, "--duration", "30")
    try:
        with client(server.endpoint) as s:
            running = wait_running(s)
            spoof = s.liveliness().declare_token(f"heli/rig1/alive/operator/{running['operator']}")
            try:
                _, err = ask(s, "lease", {"secret": "cd" * 16})  # a guess is refused
                assert "not the lease of the run in progress" in err
                operator.kill()
                operator.wait(5)
                killed = time.monotonic()
                last = wait_idle(s, timeout=10.0)["last_run"]
                took = time.monotonic() - killed
            finally:
                spoof.undeclare()
    finally:
        if operator.poll() is None:
            operator.kill()
    print(f"spoofed token: the run e-stopped {took:.2f} s after its operator was killed")
    assert last["status"] == "estopped" and "operator lease expired" in last["reason"], last
    assert took < 3.0


def test_attached_run_completes_or_stops_on_ctrl_c(server):
    done = attach(server.endpoint, "--duration", "1")
    out, err = done.communicate(timeout=60)
    assert done.returncode == 0, err
    last = json.loads(out[out.index('{\n  "last_run"') :])["last_run"]
    assert last["status"] == "completed" and last["samples"] == 1000
    operator = attach(server.endpoint, "--duration", "30")
    try:
        with client(server.endpoint) as s:
            wait_running(s)
        operator.send_signal(signal.SIGINT)
        out, err = operator.communicate(timeout=30)
    finally:
        if operator.poll() is None:
            operator.kill()
    assert operator.returncode == 0, err
    assert '"status": "stopped"' in out  # a graceful stop, not the e-stop of a lost link


#: an attached start whose operator has no token: refused after the service looked for it
GHOST = {"operator": "ghost", "operator_secret": "ab" * 16}


def refused_start_moves_nothing(server: Server, body: dict) -> None:
    """Start ``body`` (refused: its operator is not attached) and check that the refusal came
    before a single sample: no telemetry, no event, no recording, status idle."""
    heard: list[str] = []
    with client(server.endpoint) as s:
        subs = [
            s.declare_subscriber(key, lambda sample: heard.append(str(sample.key_expr)))
            for key in ("heli/rig1/state", "heli/rig1/event/**")
        ]
        _, err = ask(s, "start", body)
        assert "operator 'ghost' is not attached" in err
        time.sleep(1.0)  # a run's process that went on anyway would have run ~1000 samples
        status, _ = ask(s, "status")
        for sub in subs:
            sub.undeclare()
    assert status["state"] == "idle" and status["last_run"] is None
    assert heard == []
    recordings = server.recordings
    assert not recordings.exists() or list(recordings.iterdir()) == []


def test_start_for_an_operator_that_is_not_attached_is_refused(server):
    """Refused before the run's process wrote a voltage: it waits for the service's go (it
    ran 315-344 samples at up to ±24 V and left an .estopped.rrd before)."""
    refused_start_moves_nothing(server, {"duration_s": 10.0, **GHOST})
    with client(server.endpoint) as s:
        _, err = ask(s, "start", {"duration_s": 1.0, "operator": "a/b"})
        assert "'operator'" in err
        started, err = ask(s, "start", {"duration_s": 0.5})  # the service still serves
        assert err is None, err
        assert wait_idle(s)["last_run"]["status"] == "completed"


def test_a_refused_serial_start_sends_the_device_no_voltage(tmp_path):
    """The same refusal on the serial emulator: the device is opened and configured, but its
    log shows no voltage applied (only the e-stop latch of the plant's close)."""
    device = Emulator(tmp_path)
    cfg = tmp_path / "serial.toml"
    cfg.write_text(RELAXED.read_text() + f'\n[plant.serial]\nport = "{device.port}"\n')
    srv = Server(tmp_path / "recordings", ["--config", str(cfg)])
    try:
        refused_start_moves_nothing(srv, {"duration_s": 10.0, **GHOST, "plant": "serial"})
    finally:
        code, _ = srv.stop()
        log = device.stop()
    assert code == 0
    assert "(e-stop)" in log  # the plant was opened (its close latched the e-stop): refused after
    applied = [line for line in log.splitlines() if "applied" in line]
    assert all("v_pitch=  +0.000 V v_yaw=  +0.000 V" in line for line in applied), log


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGINT])
def test_signal_exits_within_5_s_with_the_recording_complete(tmp_path, how):
    srv = Server(tmp_path / "rec")
    with client(srv.endpoint) as s:
        started, err = ask(s, "start", {"duration_s": 30.0})
        assert err is None
        deadline = time.monotonic() + 30  # the signal lands in a running run, however loaded
        while time.monotonic() < deadline:
            status, _ = ask(s, "status")
            if status and status["state"] == "running" and status["samples"] > 200:
                break
            time.sleep(0.05)
    began = time.monotonic()
    srv.proc.send_signal(how)
    code = srv.proc.wait(timeout=5)
    assert code == 0 and time.monotonic() - began < 5, srv.proc.stderr.read()
    run = read_run(started["recording"])
    assert run.result.status == "stopped" and 100 < len(run.samples) < 30_000


def test_cli_cmd_exit_codes(server, tmp_path, cli_env):
    def cmd(*args: str) -> subprocess.CompletedProcess:
        return heli("cmd", *args, cwd=tmp_path, env=cli_env, timeout=30)

    done = cmd("status", "--connect", server.endpoint)
    assert done.returncode == 0 and json.loads(done.stdout)["state"] == "idle"
    done = cmd("stop", "--connect", server.endpoint)
    assert (
        done.returncode == 1
        and done.stderr.strip() == "error: heli/rig1/cmd/stop: no run in progress"
    )
    nobody = f"tcp/127.0.0.1:{free_port()}"
    done = cmd("status", "--connect", nobody)
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and nobody in done.stderr


def test_several_rigs_behind_one_router(tmp_path, cli_env):
    """The lab layout: `heli router`, one `heli serve --connect` per rig, clients at the router.

    rigB starts before the router exists (it joins when the router comes up)."""
    hub = f"tcp/127.0.0.1:{free_port()}"
    rig_b = Server(tmp_path / "b", ["--rig", "rigB", "--connect", hub])
    router = subprocess.Popen(
        [heli_exe(), "router", "--listen", hub], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    rig_a = None
    try:
        assert router.stdout.readline().startswith(b"heli router: listening on")
        rig_a = Server(tmp_path / "a", ["--rig", "rigA", "--connect", hub])
        deadline = time.monotonic() + 15
        while (
            listed := heli("rigs", "--connect", hub, cwd=tmp_path, env=cli_env)
        ).stdout.split() != [
            "rigA",
            "rigB",
        ] and time.monotonic() < deadline:
            time.sleep(0.3)
        assert listed.returncode == 0 and listed.stdout.split() == ["rigA", "rigB"], listed

        with client(hub) as s:
            status, err = ask(s, "status", rig="rigB")
            assert err is None and status["rig"] == "rigB" and status["state"] == "idle"
            monitor = subprocess.Popen(
                [heli_exe(), "monitor", "--rig", "rigA", "--connect", hub, "--json"]
                + ["--count", "500", "--timeout", "5"],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            try:
                assert "subscribed" in monitor.stderr.readline()
                started, err = ask(s, "start", {"duration_s": 1.0}, rig="rigA")
                assert err is None, err
                lines = monitor.communicate(timeout=30)[0].splitlines()
            finally:
                if monitor.poll() is None:
                    monitor.kill()
                    monitor.wait(5)
            assert len(lines) == 500
            assert {json.loads(line)["run_id"] for line in lines} == {started["started"]}
            assert ask(s, "status", rig="rigB")[0]["last_run"] is None  # rigB was not touched
    finally:
        for srv in (rig_a, rig_b):
            if srv is not None:
                assert srv.stop()[0] == 0
        router.send_signal(signal.SIGTERM)
        assert router.wait(10) == 0
    assert heli("rigs", "--connect", hub, cwd=tmp_path, env=cli_env).returncode != 0


def test_losing_the_router_estops_a_run_attached_through_it(tmp_path):
    hub = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [heli_exe(), "router", "--listen", hub], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    rig = operator = None
    try:
        assert router.stdout.readline().startswith(b"heli router: listening on")
        rig = Server(tmp_path / "rec", ["--rig", "rigA", "--connect", hub])
        deadline = time.monotonic() + 15
        while True:  # until the service has joined the router
            with client(hub) as s:
                if ask(s, "status", rig="rigA", timeout=1.0)[0] is not None:
                    break
            assert time.monotonic() < deadline, "rigA never joined the router"
            time.sleep(0.2)
        operator = attach(hub, "--rig", "rigA", "--duration", "30")
        with client(rig.endpoint) as s:  # the rig's own endpoint, not through the router
            wait_running(s, rig="rigA")
            router.kill()
            router.wait(5)
            last = wait_idle(s, timeout=10, rig="rigA")["last_run"]
        assert last["status"] == "estopped" and "operator link lost" in last["reason"], last
        assert read_run(last["recording"]).result.status == "estopped"
    finally:
        if operator is not None:
            operator.kill()
            operator.wait(5)
        if router.poll() is None:
            router.kill()
            router.wait(5)
        if rig is not None:
            assert rig.stop()[0] == 0


# -- security: the shipped example config ---------------------------------------------------
@pytest.fixture()
def secure_server(tmp_path):
    srv = Server(tmp_path / "recordings", ["--zenoh-config", str(SECURE)], cwd=ROOT)
    yield srv
    if srv.proc.poll() is None:
        code, _ = srv.stop()
        assert code == 0, srv.proc.stderr.read()


def test_monitor_reads_but_cannot_command(secure_server):
    with client(secure_server.endpoint, "monitor", PASSWORDS["monitor"]) as s:
        layout = list(s.get("heli/rig1/schema/state", timeout=5))
        assert layout and layout[0].ok is not None
        for op, body in (
            ("start", {"duration_s": 1.0}),
            ("stop", None),
            ("estop", None),
            ("reference", {"kind": "hold"}),
            ("status", None),
        ):
            assert ask(s, op, body, timeout=1.5) == (None, None), op
        assert list(s.get("heli/**", timeout=1.5)) == []  # a wildcard reaches nothing
    with client(secure_server.endpoint, "operator", PASSWORDS["operator"]) as s:
        status, _ = ask(s, "status")
        assert status["state"] == "idle" and status["last_run"] is None  # nothing was started


def test_a_monitor_may_subscribe_to_everything_and_gets_only_what_it_may_read(secure_server):
    """What the secure config's comment says: declaring `heli/**` is not refused; alone it
    delivers nothing (no rule includes it, the service never hears of it); beside a
    subscriber to a key the monitor may read, it delivers that key's samples, and no more."""

    def one_run() -> None:
        with client(secure_server.endpoint, "operator", PASSWORDS["operator"]) as s:
            ok, err = ask(s, "start", {"duration_s": 0.5})
            assert err is None, err
            wait_idle(s)
        time.sleep(0.3)

    def keys(sub) -> set[str]:
        seen = set()
        while (sample := sub.try_recv()) is not None:
            seen.add(str(sample.key_expr))
        return seen

    with client(secure_server.endpoint, "monitor", PASSWORDS["monitor"]) as watcher:
        everything = watcher.declare_subscriber("heli/**", zenoh.handlers.FifoChannel(10_000))
        try:
            one_run()
            assert keys(everything) == set()
            state = watcher.declare_subscriber("heli/rig1/state", zenoh.handlers.FifoChannel(10))
            try:
                one_run()
                assert keys(everything) == {"heli/rig1/state"}
            finally:
                state.undeclare()
        finally:
            everything.undeclare()


def test_operator_can_start_and_monitor_receives(secure_server):
    with client(secure_server.endpoint, "monitor", PASSWORDS["monitor"]) as watcher:
        sub = watcher.declare_subscriber("heli/rig1/state", zenoh.handlers.FifoChannel(10_000))
        try:
            with client(secure_server.endpoint, "operator", PASSWORDS["operator"]) as s:
                ok, err = ask(s, "start", {"duration_s": 1.0})
                assert err is None and ok["started"]
                got = 0
                deadline = time.monotonic() + 10
                while got < 900 and time.monotonic() < deadline:
                    if sub.try_recv() is None:
                        time.sleep(0.005)
                    else:
                        got += 1
                assert got >= 900
                assert list(s.get("heli/**", timeout=1.5)) == []  # not for operators either
                wait_idle(s)
        finally:
            sub.undeclare()


def test_operator_may_attach_a_monitor_may_not(secure_server):
    env = {**os.environ, "HELI_ZENOH_PASSWORD": PASSWORDS["operator"]}
    done = attach(secure_server.endpoint, "--duration", "1", "--user", "operator", env=env)
    out, err = done.communicate(timeout=60)
    assert done.returncode == 0 and '"status": "completed"' in out, err
    env = {**os.environ, "HELI_ZENOH_PASSWORD": PASSWORDS["monitor"]}
    done = attach(secure_server.endpoint, "--duration", "1", "--user", "monitor", env=env)
    out, err = done.communicate(timeout=60)
    assert done.returncode == 1 and "no heli service answered" in err


@pytest.mark.parametrize("user, password", [("operator", "wrong"), ("nobody", "x"), (None, None)])
def test_wrong_or_missing_credentials_cannot_connect(secure_server, user, password):
    with pytest.raises(zenoh.ZError):
        with client(secure_server.endpoint, user, password):
            pass


def test_cli_monitor_with_the_monitor_role(secure_server):
    """`heli monitor` with the monitor role: connects, and says so when there is no run."""
    done = subprocess.run(
        [
            heli_exe(),
            "monitor",
            "--connect",
            secure_server.endpoint,
            "--user",
            "monitor",
            "--password",
            PASSWORDS["monitor"],
            "--json",
            "--count",
            "1",
            "--timeout",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode != 0 and "no samples on heli/rig1/state" in done.stderr
    assert "Traceback" not in done.stderr


def test_monitor_live_view_shows_each_axis_the_loop_timing_and_the_runs_end(server):
    """The terminal view: one row per axis whose numbers are the service's own recording's at
    the step it shows, ‖Ŵ‖ / Ξ̂ / Ψ, lateness p50/p99 and misses over the last second, the
    run's state (how it ended) and samples received against expected."""
    monitor = subprocess.Popen(
        [heli_exe(), "monitor", "--connect", server.endpoint, "--runs", "1", "--timeout", "20"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "COLUMNS": "120"},
    )
    try:
        time.sleep(1.0)  # the view subscribes after fetching the schema
        with client(server.endpoint) as s:
            started, err = ask(s, "start", {"duration_s": 2.0})
            assert err is None
            out, errs = monitor.communicate(timeout=30)
            last = wait_idle(s)["last_run"]
    finally:
        if monitor.poll() is None:
            monitor.kill()
            monitor.wait(5)
    assert monitor.returncode == 0, errs
    frame = out[out.rindex("heli monitor — ") :]  # the last frame drawn
    assert f"heli monitor — rig1: completed {started['started']}" in frame
    step = int(re.search(r"step (\d+)", frame).group(1))
    run = read_run(last["recording"])
    row = {name: run.column(name)[step] for name in ("pitch", "pitch_ref", "e_yaw", "u_yaw")}
    pitch = re.search(r"pitch θ\s*│\s*(\S+)\s*│\s*(\S+)", frame)
    assert pitch.groups() == (f"{row['pitch']:+.4f}", f"{row['pitch_ref']:+.4f}")
    yaw = re.search(r"yaw φ\s*│(?:\s*\S+\s*│){2}\s*(\S+)\s*│.*│\s*(\S+)\s*│", frame)
    assert yaw.groups() == (f"{row['e_yaw']:+.5f}", f"{row['u_yaw']:+.2f}")
    assert re.search(r"‖Ŵ‖_F \d\.\d{4}\s+Ξ̂ θ/φ \S+/\S+\s+Ψ θ/φ \S+/\S+", frame), frame
    assert re.search(r"loop \(last 1 s\): lateness p50 \d+ µs, p99 \d+ µs, misses \d+", frame)
    got = re.search(r"received (\d+) of (\d+) expected \((\d+) gaps, (\d+) missing\)", frame)
    received, expected, _, missing = map(int, got.groups())
    assert received + missing == expected and received >= 0.995 * 2000, got.group(0)
    assert f"{received} samples received of {expected} expected" in out


class JsonMonitor:
    """``heli monitor --json`` in another process; its stderr lines (the run states) collected."""

    def __init__(self, endpoint: str, *args: str) -> None:
        self.proc = subprocess.Popen(
            [heli_exe(), "monitor", "--connect", endpoint, "--json", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.states = Lines(self.proc.stderr)
        self.samples = Lines(self.proc.stdout)  # read as they come: a full pipe stalls it

    def wait_for(self, needle: str, timeout: float = 30.0) -> str:
        return self.states.wait_for(needle, timeout)

    def finish(self, timeout: float = 30.0) -> tuple[int, list[str]]:
        """Wait for the monitor to end (killed after ``timeout``): exit code, sample lines."""
        try:
            self.proc.wait(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode, self.samples.close()


def test_a_monitor_started_before_the_service_waits_then_shows_the_run(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    watcher = JsonMonitor(endpoint, "--count", "1000", "--timeout", "60")
    try:
        waiting = watcher.wait_for("waiting")
        assert waiting == f"monitor: rig1: waiting (no service at {endpoint} yet)"
        assert watcher.proc.poll() is None  # it waits; it does not give up
        srv = Server(tmp_path / "rec", endpoint=endpoint)
        try:
            watcher.wait_for("monitor: rig1: idle")
            with client(endpoint) as s:
                started, err = ask(s, "start", {"duration_s": 1.0})
                assert err is None
                line = watcher.wait_for("running")
                assert line == f"monitor: rig1: running {started['started']}"
                code, samples = watcher.finish()
                assert code == 0 and len(samples) == 1000
                wait_idle(s)
        finally:
            srv.stop()
    finally:
        watcher.finish(5)


@pytest.mark.parametrize("rrd", [False, True], ids=["json", "rrd"])
def test_bad_messages_on_the_rigs_keys_do_not_kill_a_monitor(tmp_path, rrd):
    """A 3-byte state put, a run_started with "rate_hz": "abc", a run_stopped with
    "samples": "x" and an event that is not JSON: each monitor counts them, says so in one
    line (rate-limited), and goes on to show the run (before: exit 1, "unpack requires a
    buffer of 216 bytes")."""
    srv = Server(tmp_path / "rec")
    extra = ["--rrd", str(tmp_path / "mon.rrd")] if rrd else []
    watcher = JsonMonitor(srv.endpoint, "--count", "900", "--timeout", "30", *extra)
    try:
        watcher.wait_for("monitor: rig1: idle")
        with client(srv.endpoint) as s:
            s.put("heli/rig1/state", b"abc")
            bad_start = {"run_id": "fake", "step": 0, "time_s": 0.0, "kind": "run_started"}
            s.put(
                "heli/rig1/event/run_started",
                json.dumps({**bad_start, "message": "x", "rate_hz": "abc"}),
            )
            s.put(
                "heli/rig1/event/run_stopped",
                json.dumps({**bad_start, "kind": "run_stopped", "message": "x", "samples": "x"}),
            )
            s.put("heli/rig1/event/fault", b"\xff not json")
            warning = watcher.wait_for("malformed", 10.0)
            assert warning.startswith("warning: ignored ") and "rig rig1" in warning, warning
            assert watcher.proc.poll() is None  # still watching
            time.sleep(0.5)
            started, err = ask(s, "start", {"duration_s": 1.0})
            assert err is None, err
            code, samples = watcher.finish()
            wait_idle(s)
    finally:
        srv.stop()
        watcher.finish(5)
    assert code == 0, watcher.states.seen
    ours = [json.loads(line) for line in samples if started["started"] in line]
    assert len(ours) == 900
    said = [line for line in watcher.states.seen if "malformed" in line]
    assert len(said) == 1, said  # the others counted, not each told


def test_a_tripped_run_reaches_the_monitor_with_its_reason_and_the_service_log(tmp_path):
    srv = Server(tmp_path / "rec")
    # ends after the second run (its counters start anew); the timeout outlasts the pause
    watcher = JsonMonitor(srv.endpoint, "--runs", "2", "--timeout", "10")
    try:
        watcher.wait_for("monitor: rig1: idle")
        with client(srv.endpoint) as s:
            started, err = ask(  # yaw swung out at 8 rad/s: it leaves ±0.7 rad within 0.1 s
                s,
                "start",
                {"x0": [0.2, 0.5, 0.0, 8.0], "overrides": {"safety.yaw_limit_rad": 0.7}},
            )
            assert err is None
            run_id = started["started"]
            line = watcher.wait_for("tripped")
            assert line.startswith(f"monitor: rig1: tripped {run_id} (yaw ")
            assert "left the envelope ±0.700 rad)" in line
            assert wait_idle(s)["last_run"]["status"] == "tripped"
            second, err = ask(s, "start", {"duration_s": 0.5})  # the counters start anew
            assert err is None
            watcher.wait_for(f"running {second['started']}")
            watcher.wait_for(f"completed {second['started']}")
            wait_idle(s)
        code, samples = watcher.finish()
        assert code == 0 and len(samples) > 500
    finally:
        code, _ = srv.stop()
    log = srv.proc.stdout.read().splitlines()
    assert code == 0
    ours = [line for line in log if run_id in line]
    assert ours[0].startswith(f"heli serve: run {run_id} started: ppc on sim, 20 s at 1000 Hz")
    assert ours[1].startswith(f"heli serve: run {run_id} tripped (yaw ")
    assert re.search(r"\): \d+ samples, \d+ deadline misses, recording \S+\.rrd$", ours[1])
    assert any(f"run {second['started']} completed: 500 samples" in line for line in log)


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture()
def lab_certificates(tmp_path):
    """A CA, a service certificate for localhost and an operator client certificate (v3)."""
    if shutil.which("openssl") is None:
        pytest.fail("openssl is missing: scripts/test installs it")
    tls = tmp_path / "config" / "zenoh" / "tls"
    tls.mkdir(parents=True)
    _openssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca-key.pem",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=heli-lab-ca",
        cwd=tls,
    )
    for name, cn, ext in (
        ("service", "localhost", "subjectAltName=DNS:localhost,IP:127.0.0.1"),
        ("operator", "operator", "extendedKeyUsage=clientAuth"),
    ):
        _openssl(
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            f"{name}-key.pem",
            "-out",
            f"{name}.csr",
            "-subj",
            f"/CN={cn}",
            cwd=tls,
        )
        (tls / f"{name}.ext").write_text(ext + "\n")
        _openssl(
            "x509",
            "-req",
            "-in",
            f"{name}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca-key.pem",
            "-CAcreateserial",
            "-out",
            f"{name}.pem",
            "-days",
            "2",
            "-extfile",
            f"{name}.ext",
            cwd=tls,
        )
    for example in ("service-mtls.json5", "client-mtls.json5"):  # the shipped examples, as is
        shutil.copy(ROOT / "config" / "zenoh" / example, tmp_path / "config" / "zenoh" / example)
    return tmp_path


def test_mtls(lab_certificates):
    """The shipped mTLS examples: a certified client commands; no certificate, no TCP: refused."""
    lab = lab_certificates
    port = free_port()
    srv = Server(
        lab / "recordings",
        ["--listen", f"tls/localhost:{port}", "--zenoh-config", "config/zenoh/service-mtls.json5"],
        cwd=lab,
    )
    try:

        def cmd(*args: str) -> subprocess.CompletedProcess:
            return subprocess.run(
                [heli_exe(), "cmd", "status", *args],
                capture_output=True,
                text=True,
                timeout=30,
                cwd=lab,
            )

        done = cmd(
            "--connect", f"tls/localhost:{port}", "--zenoh-config", "config/zenoh/client-mtls.json5"
        )
        assert done.returncode == 0 and json.loads(done.stdout)["state"] == "idle", done.stderr
        done = cmd("--connect", f"tls/localhost:{port}")  # no client certificate
        assert done.returncode != 0 and "cannot open the zenoh session" in done.stderr
        done = cmd("--connect", f"tcp/localhost:{port}")
        assert done.returncode != 0 and "Traceback" not in done.stderr
    finally:
        code, _ = srv.stop()
    assert code == 0


# -- the monitor's recording (`heli monitor --rrd`) ------------------------------------------
def entity_rows(path: Path) -> dict[str, int]:
    """Rows of scalars per entity path in ``path``, counted from the raw chunks."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        if "Scalars:scalars" in batch.schema.names and "step" in batch.schema.names:
            entity = str(chunk.entity_path)
            rows[entity] = rows.get(entity, 0) + batch.num_rows
    return rows


def same_metrics(a: dict, b: dict, tol: float = 1e-9) -> list[str]:
    """The metric names (axis.name) whose values differ by more than ``tol`` (NaN = NaN)."""
    bad = []
    for axis in a:
        for name, x in a[axis].items():
            y = b[axis][name]
            if not ((math.isnan(x) and math.isnan(y)) or abs(x - y) <= tol):
                bad.append(f"{axis}.{name}: {x} vs {y}")
    return bad


def test_a_monitor_started_before_the_service_records_the_runs_as_the_service_did(
    tmp_path, cli_env
):
    """`heli monitor --rrd` waits for a service that is not up, then records each run it sees
    as a recording of its own: every entity of the run's law with ≥ 99.5 % of the samples, the
    same numbers as the service's recording, metrics equal within 1e-9, readable by report and
    compare; a baseline's run (lqr_i) without the seed's entities."""
    from heli_service.record.contract import entities_of, entity_path
    from heli_service.run.result import metrics_of
    from heli_service.schema import COLUMN

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    target = tmp_path / "mon.rrd"
    watcher = JsonMonitor(endpoint, "--rrd", str(target), "--runs", "2", "--timeout", "60")
    srv = None
    try:
        watcher.wait_for("waiting")
        srv = Server(tmp_path / "rec", endpoint=endpoint)
        watcher.wait_for("monitor: rig1: idle")
        with client(endpoint) as s:
            first, err = ask(s, "start", {"duration_s": 2.0})
            assert err is None, err
            watcher.wait_for(f"running {first['started']}")
            served = wait_idle(s)["last_run"]
            assert served["run_id"] == first["started"] and served["status"] == "completed"
            second, err = ask(s, "start", {"duration_s": 0.5, "variant": "lqr_i"})
            assert err is None, err
            code, _ = watcher.finish(60)
            assert code == 0, watcher.states.seen
    finally:
        watcher.finish(5)
        if srv is not None:
            srv.stop()
    later = tmp_path / f"mon-{second['started']}.rrd"
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_file()) == sorted(
        [target.name, later.name]
    )
    rows = entity_rows(target)
    for entity in entities_of("ppc"):
        assert rows.get(entity_path("", entity.path), 0) >= 0.995 * 2000, (entity.path, rows)
    assert "/control/integral" not in rows  # the seed's law has no integrator
    baseline = entity_rows(later)
    assert "/control/integral" in baseline and "/ppc/psi" not in baseline
    own, seen = read_run(served["recording"]), read_run(target)
    assert seen.properties["run_id"] == first["started"]
    assert seen.config.model_dump() == own.config.model_dump()  # from heli/<rig>/run/info
    assert (
        seen.result.status == "completed"
        and seen.result.received is not None
        and seen.result.received >= 1990
    )
    kinds = [str(e.kind) for e in seen.events]
    assert kinds[0] == "run_started" and kinds[-1] == "run_stopped"
    assert [e.kind for e in seen.events] == [e.kind for e in own.events]
    steps = np.intersect1d(own.column("step"), seen.column("step"))
    assert len(steps) >= 0.995 * 2000
    mine = own.samples[np.isin(own.column("step"), steps)]
    theirs = seen.samples[np.isin(seen.column("step"), steps)]
    others = [i for name, i in COLUMN.items() if name != "period_s"]
    assert np.array_equal(mine[:, others], theirs[:, others], equal_nan=True)
    assert np.all(np.isnan(theirs[:, COLUMN["period_s"]]))  # not in the telemetry
    bad = same_metrics(
        metrics_of(mine, own.events, own.config), metrics_of(theirs, seen.events, seen.config)
    )
    assert not bad, bad
    assert read_run(later).properties["variant"] == "lqr_i"
    report = heli("report", str(target), cwd=tmp_path, env=cli_env)
    assert report.returncode == 0 and "completed" in report.stdout, report.stderr
    compared = heli("compare", str(target), str(later), cwd=tmp_path, env=cli_env)
    assert compared.returncode == 0, compared.stderr


def test_a_run_through_a_router_is_monitored_into_a_recording(tmp_path):
    hub = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [heli_exe(), "router", "--listen", hub], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    rig = watcher = None
    target = tmp_path / "through-router.rrd"
    try:
        assert router.stdout.readline().startswith(b"heli router: listening on")
        rig = Server(tmp_path / "rec", ["--rig", "rigR", "--connect", hub])
        watcher = JsonMonitor(hub, "--rig", "rigR", "--rrd", str(target), "--runs", "1")
        watcher.wait_for("monitor: rigR: idle")
        with client(hub) as s:
            started, err = ask(s, "start", {"duration_s": 1.0}, rig="rigR")
            assert err is None, err
            code, samples = watcher.finish(60)
            assert code == 0, watcher.states.seen
            wait_idle(s, rig="rigR")
    finally:
        if watcher is not None:
            watcher.finish(5)
        if rig is not None:
            assert rig.stop()[0] == 0
        router.send_signal(signal.SIGTERM)
        router.wait(10)
    run = read_run(target)
    assert run.properties["run_id"] == started["started"] and len(run.samples) >= 995
    assert run.result.status == "completed"


def test_the_monitor_role_records_a_run_with_its_config(secure_server, tmp_path):
    """The secure config lets a monitor read `heli/<rig>/run/info`: its recording reads back."""
    target = tmp_path / "secure.rrd"
    watcher = JsonMonitor(
        secure_server.endpoint,
        *("--user", "monitor", "--password", PASSWORDS["monitor"]),
        *("--rrd", str(target), "--runs", "1"),
    )
    try:
        watcher.wait_for("monitor: rig1: idle")
        with client(secure_server.endpoint, "operator", PASSWORDS["operator"]) as s:
            _, err = ask(s, "start", {"duration_s": 1.0})
            assert err is None, err
            code, _ = watcher.finish(60)
            assert code == 0, watcher.states.seen
            wait_idle(s)
    finally:
        watcher.finish(5)
    run = read_run(target)
    assert len(run.samples) >= 995 and run.config.run.rate_hz == 1000.0
