"""The recorder supervised: stalled or killed during a ``heli serve`` run, a full disk, a
``.partial`` read as what it is, a run that did not end well named so.

Real processes throughout: ``heli serve`` and ``heli run`` as a user starts them, the recorder
child found in the process tree and signalled, a 2 MB tmpfs for the full disk.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import RELAXED, assert_one_line_error, heli, heli_exe, serving

from heli_service.record.readback import read_run
from heli_service.record.rrd_file import whole_length

RECORDER_MODULE = "heli_service.record.process"


def recorder_pid(ancestor: int, timeout_s: float = 10.0) -> int:
    """The pid of ``python -m heli_service.record.process`` among ``ancestor``'s descendants
    (``heli run``'s child; ``heli serve``'s grandchild, under its run's process)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        parents: dict[int, int] = {}
        recorders: list[int] = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                stat = (entry / "stat").read_text()
                cmdline = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
            if RECORDER_MODULE.encode() in cmdline:
                recorders.append(int(entry.name))
        for pid in recorders:
            up = parents.get(pid, 0)
            while up > 1 and up != ancestor:
                up = parents.get(up, 0)
            if up == ancestor:
                return pid
        time.sleep(0.05)
    raise AssertionError(f"no recorder under {ancestor}")


def ask(session, op: str, body=None, timeout: float = 5.0) -> tuple[dict | None, float]:
    """The ok reply of ``op`` (None if none or an error) and how long it took [s]."""
    began = time.monotonic()
    payload = None if body is None else json.dumps(body)
    for reply in session.get(f"heli/rig1/cmd/{op}", payload=payload, timeout=timeout):
        took = time.monotonic() - began
        return (json.loads(reply.ok.payload.to_string()) if reply.ok else None), took
    return None, time.monotonic() - began


def wait_running(session, samples: int = 500) -> dict:
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        status, _ = ask(session, "status")
        if status and status["state"] == "running" and status["samples"] >= samples:
            return status
        time.sleep(0.05)
    raise AssertionError("the run did not get going")


#: Up to two reruns: on this 2-vCPU VM a quiet run (no kill, no command) had a sample 10.4 ms
#: late and 15 misses of 3500 (2026-12-24, the hypervisor's own stalls), while the defect this
#: guards against (the loop waiting on the stopped recorder) is the same in every run.
@pytest.mark.flaky(reruns=2)
@pytest.mark.parametrize("how", [signal.SIGSTOP, signal.SIGKILL], ids=["sigstop", "sigkill"])
def test_a_stalled_or_killed_recorder_leaves_the_service_answering(tmp_path, cli_env, how):
    with serving(tmp_path / "recordings") as (proc, session, _):
        told = []  # the recorder events monitors hear, as they happen
        events = session.declare_subscriber("heli/rig1/event/recorder", told.append)
        started, _ = ask(session, "start", {"duration_s": 30.0})
        assert started is not None
        wait_running(session)
        pid = recorder_pid(proc.pid)
        os.kill(pid, how)
        try:
            time.sleep(3.0)  # past recording.stall_s (2 s): the loop has noticed
            assert len(told) == 1, "the loss is told during the run"
            live = json.loads(told[0].payload.to_string())
            assert "the run goes on unrecorded" in live["message"], live
            assert live["time_s"] >= 0.399, live  # the last 200-row block before sample 500
            events.undeclare()
            status, took = ask(session, "status")
            assert status is not None and status["state"] == "running" and took < 1.0, took
            done = heli("cmd", "status", "--connect", proc.args[3], cwd=tmp_path, env=cli_env)
            assert done.returncode == 0 and json.loads(done.stdout)["state"] == "running"
            stopped, took = ask(session, "stop")
            assert stopped is not None and took < 1.0, took
            status, took = ask(session, "status")
            assert took < 1.0, took
        finally:
            if how is signal.SIGSTOP:
                try:
                    os.kill(pid, signal.SIGCONT)
                except ProcessLookupError:
                    pass
        last = status["last_run"]
        print(f"{how.name}: stop answered in {took:.3f} s; last run {last}")
        assert last["status"] == "stopped" and last["samples"] > 1000
        assert "recording lost at" in last["reason"], last
        # killing it cost the loop nothing: the loop never waited on it. When its thread
        # waited for the stopped process, a sample was 15 ms late (15 misses in a row). The
        # count of misses cannot tell that apart on this VM: a quiet run beside no kill and no
        # command missed 0-15 deadlines of 3500 (2026-12-24, hypervisor jitter, each sample
        # at most 2.8 ms late); how late the latest sample was can.
        assert last["loop"]["lateness_max_s"] < 0.010, last["loop"]
        assert last["deadline_misses"] < 0.01 * last["samples"], last
        cause = "stalled" if how is signal.SIGSTOP else "killed (SIGKILL)"
        assert cause in last["reason"], last
        partial = Path(last["recording"])
        assert partial.name.endswith(".rrd.partial") and partial.exists()
        with pytest.raises(ProcessLookupError):  # the recorder was killed, not left stopped
            os.kill(pid, 0)
    done = heli("report", "--partial", str(partial), cwd=tmp_path, env=cli_env)
    assert done.returncode == 0, done.stderr
    assert "the run did not end in this recording" in done.stdout


def test_stop_right_after_a_stall_answers_at_once_and_status_tells_the_end(tmp_path):
    """A stop before the stall is noticed: the loop stops (0 V) and the stop is answered
    within 1 s, without the outcome; status says ``stopping`` while the recording is closed
    (at most recording.close_timeout_s, 3 s), then how the run ended."""
    with serving(tmp_path / "recordings") as (proc, session, _):
        ask(session, "start", {"duration_s": 30.0})
        wait_running(session)
        pid = recorder_pid(proc.pid)
        os.kill(pid, signal.SIGSTOP)
        try:
            stopped, took = ask(session, "stop", timeout=10.0)
            print(f"stop right after SIGSTOP answered in {took:.3f} s")
            assert stopped is not None and took < 1.0, took
            assert stopped["stopped"] and stopped["last_run"] is None, stopped
            status, took = ask(session, "status")
            assert status["state"] == "stopping" and took < 1.0, (status, took)
            samples = status["samples"]
            deadline = time.monotonic() + 3.0 + 2.0
            while status["state"] != "idle" and time.monotonic() < deadline:
                time.sleep(0.1)
                status, took = ask(session, "status")
                assert took < 1.0, took
        finally:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        assert status["state"] == "idle", status
        last = status["last_run"]
        assert last["status"] == "stopped" and last["samples"] == samples, (last, samples)
        assert "recording lost" in last["reason"]


@pytest.fixture()
def full_disk(tmp_path):
    """A 2 MB tmpfs (skipped where mounting is refused)."""
    folder = tmp_path / "full"
    folder.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(folder)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a 2 MB tmpfs here: {done.stderr.strip()}")
    yield folder
    subprocess.run(["umount", "-l", str(folder)], check=False)


@pytest.mark.parametrize("realtime", [True, False], ids=["recorder-process", "inline"])
def test_a_full_disk_is_one_line_exit_1_and_a_readable_partial(
    full_disk, tmp_path, cli_env, realtime
):
    record = full_disk / "x.rrd"
    pace = ["--realtime", "--duration", "8"] if realtime else ["--duration", "40"]
    done = heli(
        "run", *pace, "--record", str(record), "--config", str(RELAXED), cwd=tmp_path, env=cli_env
    )
    print(done.stderr)
    assert done.returncode == 1
    assert_one_line_error(done, "recording lost at", "no space left", "heli report --partial")
    partial = full_disk / "x.rrd.partial"
    assert not record.exists() and partial.stat().st_size > 100_000
    assert whole_length(partial) == partial.stat().st_size  # no torn last message
    run = read_run(partial)
    assert len(run.samples) > 1000 and run.result is None
    report = heli("report", "--partial", str(partial), cwd=tmp_path, env=cli_env)
    assert report.returncode == 0 and "did not end" in report.stdout, report.stderr

    # Into the disk that is now full: one line, and no empty file left behind.
    again = full_disk / "y.rrd"
    done = heli("run", *pace, "--record", str(again), cwd=tmp_path, env=cli_env)
    assert done.returncode in (1, 2)
    assert_one_line_error(done, "no space left")
    assert [p.stat().st_size for p in full_disk.iterdir() if p.stat().st_size == 0] == []


def test_a_read_only_folder_is_one_line_before_the_start(full_disk, tmp_path, cli_env):
    subprocess.run(["mount", "-o", "remount,ro", str(full_disk)], check=True)
    done = heli(
        "run", "--duration", "1", "--record", str(full_disk / "x.rrd"), cwd=tmp_path, env=cli_env
    )
    assert done.returncode == 2
    assert_one_line_error(done, "not writable")


def test_the_partial_hint_tells_the_truth(tmp_path, cli_env):
    """A recording that was never closed: refused with a hint that works, also once renamed."""
    record = tmp_path / "x.rrd"
    run = subprocess.Popen(
        [heli_exe(), "run", "--realtime", "--duration", "30", "--record", str(record)]
        + ["--config", str(RELAXED)],
        cwd=tmp_path,
        env=cli_env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    partial = tmp_path / "x.rrd.partial"
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (
            not partial.exists() or partial.stat().st_size < 300_000
        ):
            time.sleep(0.1)
    finally:
        run.kill()  # the control process dies: the recorder keeps what it has
        run.wait(10)
    time.sleep(1.0)
    done = heli("report", str(partial), cwd=tmp_path, env=cli_env)
    assert done.returncode == 2
    assert_one_line_error(done, f"heli report --partial {partial}")
    done = heli("report", "--partial", str(partial), cwd=tmp_path, env=cli_env)
    assert done.returncode == 0, done.stderr
    assert "did not end" in done.stdout and "no outcome" in done.stdout
    renamed = tmp_path / "renamed.rrd"
    partial.rename(renamed)
    done = heli("report", str(renamed), cwd=tmp_path, env=cli_env)
    assert_one_line_error(done, "incomplete", f"heli report --partial {renamed}")
    done = heli("report", "--partial", "--json", str(renamed), cwd=tmp_path, env=cli_env)
    assert done.returncode == 0
    assert json.loads(done.stdout)["status"] == {"ppc": "did not end (unfinished recording)"}


def test_a_run_that_did_not_end_well_is_named_and_reported_so(tmp_path, cli_env):
    record = tmp_path / "x.rrd"
    done = heli(
        "run",
        "--duration",
        "3",
        "--record",
        str(record),
        "--x0",
        "0.2,0,6,0",  # rising at 6 rad/s, 0.05 rad below the limit: the supervisor trips
        "--set",
        "safety.pitch_limit_rad=0.25",
        "--set",
        "reference.kind=hold",
        cwd=tmp_path,
        env=cli_env,
    )
    assert done.returncode == 1
    marked = tmp_path / "x.tripped.rrd"
    assert marked.exists() and not record.exists(), list(tmp_path.iterdir())
    assert read_run(marked).result.status == "tripped"
    report = heli("report", str(marked), cwd=tmp_path, env=cli_env)
    assert report.returncode == 0 and "the run tripped" in report.stdout, report.stdout


def _maps_rerun(pid: int) -> bool:
    try:
        return "rerun_bindings" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def test_the_recorder_process_loads_rerun_before_its_run_starts(tmp_path):
    """A real-time run's Recorder starts its process when it is made, so that the ~0.9 s of
    loading rerun overlaps the run's own start-up (the plant, the kernels); it makes no file
    until the run starts, and a run that never starts ends it (``discard``)."""
    from heli_service.config import load
    from heli_service.errors import HeliError
    from heli_service.record.writer import Recorder
    from heli_service.run.loop import run_experiment

    waiting = Recorder(tmp_path / "never.rrd", background=True)
    pid = waiting._spawned.pid
    deadline = time.monotonic() + 30.0
    while not _maps_rerun(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _maps_rerun(pid), "the recorder process did not load rerun on its own"
    assert waiting._spawned.poll() is None and list(tmp_path.iterdir()) == []
    waiting.discard()
    assert not Path(f"/proc/{pid}").exists() and list(tmp_path.iterdir()) == []

    # a run refused before its start (no such serial port) lets its recorder's process go
    cfg = load(overrides={"plant.kind": "serial", "plant.serial.port": str(tmp_path / "none")})
    refused = Recorder(tmp_path / "refused.rrd", background=True)
    pid = refused._spawned.pid
    with pytest.raises(HeliError, match="none"):
        run_experiment(cfg, taps=[refused])
    assert not Path(f"/proc/{pid}").exists() and list(tmp_path.iterdir()) == []


def test_a_stalled_recorder_is_killed_without_the_loops_thread_waiting(tmp_path):
    """lost() runs on the loop's thread (once per block): it kills a stalled recorder and
    returns; the wait for the process and the closing of its pipes are another thread's (it
    waited there up to 1 s: 31-39 late samples in a row, issue 22)."""
    import threading

    from heli_service.record.process import ROWS, RecorderProcess

    recorder = RecorderProcess(
        "stall-test", tmp_path / "stall.rrd.partial", [], 1.0, 24.0, {}, stall_s=0.2
    )
    waited_on: list[str] = []
    wait = recorder.proc.wait

    def spy(timeout=None):
        waited_on.append(threading.current_thread().name)
        return wait(timeout)

    recorder.proc.wait = spy
    os.kill(recorder.proc.pid, signal.SIGSTOP)
    payload = bytes(1 << 16)
    deadline = time.monotonic() + 10.0
    while recorder.lost() is None:  # frames queue up behind the stopped process
        assert time.monotonic() < deadline, "the stall was not noticed"
        recorder._send(ROWS, payload)
        time.sleep(0.01)
    assert "stalled" in recorder.lost()
    assert threading.current_thread().name not in waited_on
    recorder._reaper.join(10.0)
    assert recorder.proc.poll() is not None  # killed, and reaped by the reaper
    assert waited_on and set(waited_on) == {"heli-recorder-reap"}
