"""Shared fixtures: runs that several tests inspect are simulated once per session."""

from __future__ import annotations

import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import pytest

from heli_service import config
from heli_service.run.loop import run_experiment
from heli_service.run.result import RunResult

ROOT = Path(__file__).resolve().parent.parent
MISMATCH_TOML = ROOT / "tests" / "data" / "mismatch.toml"


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """Compile (or load) the control law's kernels before any test, so that the CLI runs
    tests start load them from the cache and print no "compiling the control law" line."""
    from heli_service.compiled import compiled_closed_loop, compiled_law_step

    compiled_law_step()
    compiled_closed_loop()


def heli_exe() -> str:
    """The installed console script (the real CLI a user runs)."""
    exe = Path(sys.executable).with_name("heli")
    return str(exe) if exe.exists() else shutil.which("heli") or "heli"


def heli(
    *args: str, cwd: Path, env: dict[str, str], timeout: float = 120, **kw
) -> subprocess.CompletedProcess:
    """``heli *args`` as a user runs it, output captured."""
    return subprocess.run(
        [heli_exe(), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, **kw
    )


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    return free_ports(1)[0]


class Lines:
    """The lines of a child's stream, read as they come (a full pipe would stall the child)."""

    def __init__(self, stream: IO[str]) -> None:
        self.seen: list[str] = []
        self._new: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._reader.start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            self.seen.append(line.rstrip("\n"))
            self._new.put(line.rstrip("\n"))

    def wait_for(self, needle: str, timeout_s: float = 30.0) -> str:
        """The next line containing ``needle``; AssertionError (with what came) after the wait."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._new.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if needle in line:
                return line
        raise AssertionError(f"{needle!r} not among {self.seen}")

    def close(self, timeout_s: float = 5.0) -> list[str]:
        """Every line, once the stream has ended (the child exited)."""
        self._reader.join(timeout_s)
        return self.seen


@pytest.fixture(scope="session")
def paper_ppc() -> RunResult:
    return run_experiment(config.load())


@pytest.fixture(scope="session")
def paper_no_ppc() -> RunResult:
    return run_experiment(config.load(overrides={"run.variant": "no_ppc"}))


@pytest.fixture()
def cli_env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("HELI_DEBUG", None)
    env["COLUMNS"] = "120"
    return env


# -- Helpers several test modules use (a test module imports only from here) ----------------


def assert_one_line_error(done: subprocess.CompletedProcess, *needles: str) -> None:
    """The command failed with one ``error:`` line on stderr holding every needle (no traceback)."""
    assert done.returncode != 0
    assert "Traceback" not in done.stderr and "Traceback" not in done.stdout
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("error: ")
    for needle in needles:
        assert needle in lines[0], lines[0]


def free_ports(n: int) -> list[int]:
    """``n`` distinct ports that are free on 127.0.0.1 right now."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def blueprint_views(node) -> list:
    """Every view of a Rerun blueprint (or container), walked through its containers."""
    import rerun.blueprint as rrb

    if isinstance(node, rrb.Blueprint):
        return blueprint_views(node.root_container)
    if isinstance(node, rrb.View):
        return [node]
    return [view for child in node.contents for view in blueprint_views(child)]


RELAXED = ROOT / "tests" / "data" / "relaxed.toml"  # deadline misses are not under test
#: remote start overrides that would loosen the service's limits (each must be refused)
UNSAFE = {
    "safety.pitch_limit_rad": 1000,
    "safety.deadline_miss_budget": 1_000_000_000,
    "plant.limits.pitch_v": [-1e6, 1e6],
    "controller.u_max": [1e5, 1e5],
}


def zenoh_client(endpoint: str):
    """A Zenoh client config to ``endpoint`` (loopback, no multicast scouting)."""
    import json

    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


@contextmanager
def serving(recordings: Path, config_file: Path = RELAXED, env: dict[str, str] | None = None):
    """``heli serve`` (the relaxed config unless ``config_file``) on a free loopback port: (its
    process, a client session to it, its endpoint); SIGTERM at the end, then SIGKILL."""
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [heli_exe(), "serve", "--listen", endpoint, "--recordings", str(recordings)]
        + ["--config", str(config_file)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("heli serve:"), line + proc.stderr.read()
        session = zenoh.open(zenoh_client(endpoint))
        try:
            yield proc, session, endpoint
        finally:
            session.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)


class Emulator:
    """`heli emulator` as a child process; :attr:`port` is the pseudo-terminal it serves."""

    def __init__(self, tmp_path: Path, *args: str) -> None:
        self.log_path = tmp_path / "emulator.log"
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen(
            [heli_exe(), "emulator", *args], stdout=subprocess.PIPE, stderr=self._log, text=True
        )
        self.port = self.proc.stdout.readline().strip()
        assert self.port.startswith("/dev/"), self.port

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()
        return self.log_path.read_text()


@pytest.fixture()
def read_only_folder(tmp_path):
    """A folder nobody can write to: permission bits for users, a read-only mount for root."""
    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o555)
        yield folder
        folder.chmod(0o755)
        return
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(folder)])
    if mounted.returncode != 0:
        pytest.skip("cannot mount a read-only tmpfs here")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=True)
