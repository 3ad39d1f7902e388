"""A sweep's plan, its folder, and its chunks on workers: a local process pool by default, a
Dask distributed cluster with a scheduler address.

The plan (base config, varied keys, scenarios, variants, chunk size) is written first, as
``DIR/sweep.json``; each chunk's rows are written as ``DIR/chunks/chunk-<i>.parquet`` the moment
the chunk comes back, so an interrupted sweep keeps every finished chunk and ``--resume`` runs
only the others. The results table is the chunks in plan order: the same whichever workers ran
them, in whatever order they finished.

A sweep whose every task runs in the compiled chunk (:mod:`heli_service.sweep.batch`: the
built-in laws and compiled plug-ins on the ideal simulator) runs its chunks in its own process,
each chunk one kernel call on every core (numba's threads): no worker processes to start.
Otherwise local workers are a :class:`multiprocessing.pool.Pool` (spawned processes that ignore Ctrl-C,
so the parent alone decides what an interrupt keeps, and that ``terminate`` stops at once; a
``concurrent.futures`` pool cannot drop a running task): no dependency beyond the standard
library and ~1 s to start, where a Dask ``LocalCluster`` adds a scheduler and nanny
processes to a 2-core machine for nothing the pool does not do. Dask (``--scheduler``) is for
more machines than one; its workers must have heli_service installed.
"""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from heli_service.config import Config
from heli_service.errors import ConfigError
from heli_service.net import unreachable
from heli_service.schema import Variant
from heli_service.sweep.engine import ChunkDone, ChunkJob, Task, chunk_jobs, run_chunk
from heli_service.sweep.spec import Value, check_base, parse_vary, scenario_config, scenario_values

PLAN_FILE = "sweep.json"
CHUNKS_DIR = "chunks"
PLAN_VERSION = 1
MAX_CHUNK = 64  #: tasks per chunk at most: a Dask task costs ~ms, a chunk of runs ~s


@dataclass(frozen=True)
class Plan:
    """Everything that defines a sweep's results (stored as ``sweep.json``)."""

    base: dict[str, Any]  #: the base config, ``model_dump(mode="json")``
    vary: list[list[str]]  #: [KEY, SPEC] as given
    random: int | None
    seed: int
    variants: list[str]
    chunk_size: int
    scenarios: list[list[Value]]  #: one list of values per scenario, in ``keys`` order
    #: every task would run in the compiled chunk (sweep.batch.fits), as make_plan found;
    #: None: not looked at (a stored plan, resumed). Not stored: it follows from the rest.
    batched: bool | None = field(default=None, compare=False)

    @property
    def keys(self) -> list[str]:
        """The varied keys, in the order given."""
        return [key for key, _ in self.vary]

    def tasks(self) -> list[Task]:
        """Every scenario × variant, scenario-major (the table's row order)."""
        return [
            Task(number, variant, tuple(values))
            for number, values in enumerate(self.scenarios)
            for variant in self.variants
        ]

    def jobs(self) -> list[ChunkJob]:
        """The tasks in chunks of ``chunk_size``."""
        return chunk_jobs(self.base, self.keys, self.tasks(), self.chunk_size)

    def config(self, task: Task) -> Config:
        """The config a task runs."""
        return scenario_config(self.base, self.keys, task.values, task.variant)

    def to_json(self) -> dict[str, Any]:
        """Plain data, as stored."""
        data = asdict(self)
        data.pop("batched")
        return {"version": PLAN_VERSION, **data}

    def all_batched(self) -> bool:
        """Every task would run in the compiled chunk (:func:`heli_service.sweep.batch.fits`)."""
        if self.batched is None:
            from heli_service.sweep.batch import fits

            return all(fits(self.config(task)) for task in self.tasks())
        return self.batched

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Plan:
        """The inverse of :meth:`to_json`."""
        fields = {k: v for k, v in data.items() if k != "version"}
        return cls(**fields)


def default_chunk_size(tasks: int, workers: int) -> int:
    """About four chunks per worker (a late chunk does not leave the others idle long), at
    most :data:`MAX_CHUNK` tasks each."""
    return max(1, min(MAX_CHUNK, -(-tasks // (4 * max(1, workers)))))


def make_plan(
    base: Config,
    vary_items: Sequence[str],
    variants: Sequence[Variant | str],
    *,
    random: int | None = None,
    seed: int = 0,
    chunk_size: int | None = None,
    workers: int = 1,
) -> Plan:
    """Parse and check a sweep (every scenario × variant config is validated and checked for
    a safe start now, so a bad value is one line before anything runs)."""
    from heli_service.run.safety import check_start
    from heli_service.sweep.batch import fits

    check_base(base)
    if not vary_items:
        raise ConfigError("a sweep needs at least one --vary KEY=SPEC")
    if random is not None and random < 1:
        raise ConfigError(f"--random must be ≥ 1, got {random}")
    varies = [parse_vary(item, base) for item in vary_items]
    keys = [v.key for v in varies]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--vary names a key twice: {', '.join(keys)}")
    scenarios = [list(values) for values in scenario_values(varies, random, seed)]
    base_data = base.model_dump(mode="json")
    n_tasks = len(scenarios) * len(variants)
    size = chunk_size or default_chunk_size(n_tasks, workers)
    plan = Plan(
        base_data,
        [[v.key, v.spec] for v in varies],
        random,
        seed,
        [str(v) for v in variants],
        size,
        scenarios,
    )
    batched = True
    for task in plan.tasks():
        cfg = plan.config(task)
        try:
            check_start(cfg)
        except ConfigError as exc:
            shown = ", ".join(f"{k}={v}" for k, v in zip(keys, task.values, strict=True))
            raise ConfigError(f"--vary {shown}: {exc}") from None
        batched = batched and fits(cfg)
    return replace(plan, batched=batched)


class SweepDir:
    """The folder of a sweep: its plan, its chunks, its results."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.chunks = self.path / CHUNKS_DIR

    @property
    def plan_path(self) -> Path:
        """``DIR/sweep.json``."""
        return self.path / PLAN_FILE

    def read_plan(self) -> Plan | None:
        """The stored plan (None: no sweep here yet)."""
        if not self.plan_path.exists():
            return None
        try:
            return Plan.from_json(json.loads(self.plan_path.read_text()))
        except (ValueError, TypeError, KeyError) as exc:
            raise ConfigError(f"{self.plan_path} is not a sweep plan ({exc})") from None

    def start(self, plan: Plan) -> None:
        """Make the folder and store the plan (refused if the folder holds something else)."""
        if self.path.exists() and not self.path.is_dir():
            raise ConfigError(f"--out {self.path} is a file, not a folder")
        if self.path.is_dir() and any(self.path.iterdir()):
            raise ConfigError(
                f"--out {self.path} is not empty; choose an empty or new folder"
                + (
                    " (or add --resume to finish the sweep there)"
                    if self.plan_path.exists()
                    else ""
                )
            )
        try:
            self.chunks.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out {self.path} cannot be created ({exc.strerror})") from None
        tmp = self.plan_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(plan.to_json(), indent=1))
        tmp.replace(self.plan_path)

    def open(self, plan: Plan | None, *, resume: bool) -> Plan:
        """The sweep to run here: ``plan``, stored in a new folder (:meth:`start`); with
        ``resume`` the stored one, which ``plan`` (what the options describe, None when they
        give only the folder) must not contradict."""
        if not resume:
            if plan is None:
                raise ConfigError("a new sweep needs its scenarios (--vary, or --resume)")
            self.start(plan)
            return plan
        stored = self.read_plan()
        if stored is None:
            raise ConfigError(f"--resume: {self.plan_path} does not exist; nothing to resume")
        if plan is not None and _defining(plan) != _defining(stored):
            raise ConfigError(
                f"--resume: the options describe another sweep than {self.plan_path}; "
                "give only --out (and --scheduler) to finish the stored one"
            )
        return stored

    def chunk_path(self, index: int) -> Path:
        """``DIR/chunks/chunk-<index>.parquet``."""
        return self.chunks / f"chunk-{index:06d}.parquet"

    def done(self) -> set[int]:
        """The indexes of the chunks written so far."""
        if not self.chunks.is_dir():
            return set()
        return {int(p.stem.split("-")[1]) for p in self.chunks.glob("chunk-*.parquet")}

    def write_chunk(self, done: ChunkDone) -> None:
        """Write a finished chunk (whole or not at all: written aside, then renamed)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist(done.rows)
        table = table.replace_schema_metadata({"wall_s": json.dumps(done.wall_s)})
        path = self.chunk_path(done.index)
        tmp = path.with_suffix(".tmp")
        pq.write_table(table, tmp)
        tmp.replace(path)

    def read_chunks(self, indexes: Sequence[int]) -> tuple[list[dict[str, Any]], list[float]]:
        """The rows of chunks ``indexes`` in that order, and each row's wall time [s]."""
        import pyarrow.parquet as pq

        rows: list[dict[str, Any]] = []
        walls: list[float] = []
        for index in indexes:
            table = pq.read_table(self.chunk_path(index))
            rows.extend(table.to_pylist())
            walls.extend(json.loads((table.schema.metadata or {}).get(b"wall_s", b"[]")))
        return rows, walls


def _defining(plan: Plan) -> dict[str, Any]:
    """What decides a sweep's results (the chunking does not), as JSON reads it back."""
    data = plan.to_json()
    data.pop("chunk_size")
    return json.loads(json.dumps(data))


def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the parent (it keeps what finished and stops them)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def local_workers() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@contextmanager
def _local(jobs: Sequence[ChunkJob], workers: int) -> Iterator[Iterator[ChunkDone]]:
    import multiprocessing

    pool = multiprocessing.get_context("spawn").Pool(
        max(1, min(workers, len(jobs))), initializer=_ignore_sigint
    )
    try:
        yield pool.imap_unordered(run_chunk, jobs, chunksize=1)
        pool.close()
    finally:
        pool.terminate()  # after close: the workers have exited; interrupted: stop them now
        pool.join()


@contextmanager
def _in_process(jobs: Sequence[ChunkJob], workers: int) -> Iterator[Iterator[ChunkDone]]:
    """Every chunk in this process, one after the other, each one compiled call on
    ``workers`` of numba's threads: no worker processes to start (each would import the
    package and load the kernels again). A Ctrl-C is taken between chunks."""
    yield (run_chunk(replace(job, threads=workers)) for job in jobs)


@contextmanager
def _dask(jobs: Sequence[ChunkJob], address: str) -> Iterator[Iterator[ChunkDone]]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError(
            "--scheduler needs Dask: pip install 'heli-service[dask]' (here and on the workers)"
        ) from None
    refused = _unreachable(address)
    if refused is not None:  # Dask's client would retry a refused connection for its timeout
        raise ConfigError(f"--scheduler {address}: cannot reach a Dask scheduler ({refused})")
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {address}: cannot reach a Dask scheduler ({exc})") from None
    except Exception as exc:  # something answered, not in Dask's protocol (e.g. a MemoryError
        # from a length read off another server's bytes)
        raise ConfigError(
            f"--scheduler {address}: what answers there is not a Dask scheduler"
            f" ({type(exc).__name__}); check the address and port"
        ) from None
    futures = client.map(run_chunk, list(jobs), pure=False)
    try:
        yield (future.result() for future in as_completed(futures))
    finally:
        client.cancel(futures)
        client.close()


def _unreachable(address: str) -> str | None:
    """Why nothing accepts a connection at a ``tcp://`` or ``tls://`` scheduler ``address``
    (the OS's words), or None when something does (or the address is of another kind)."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        protocol, location = parse_address(address)
        host, port = parse_host_port(location)
    except ValueError:
        return None  # Dask's client says what is wrong with it
    return unreachable(host, port) if protocol in ("tcp", "tls") else None


@contextmanager
def chunk_results(
    jobs: Sequence[ChunkJob],
    scheduler: str | None = None,
    workers: int | None = None,
    in_process: bool = False,
) -> Iterator[Iterator[ChunkDone]]:
    """Run ``jobs`` and hand back each finished chunk as it finishes: with ``in_process``
    (every task runs in the compiled chunk) here, on ``workers`` of numba's threads; else on
    ``workers`` local processes (default all cores), or on the Dask cluster at ``scheduler``."""
    if not jobs:
        yield iter(())
    elif scheduler:
        with _dask(jobs, scheduler) as done:
            yield done
    elif in_process:
        with _in_process(jobs, workers or local_workers()) as done:
            yield done
    else:
        with _local(jobs, workers or local_workers()) as done:
            yield done


def run_pending(
    folder: SweepDir,
    plan: Plan,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    on_chunk: Callable[[ChunkDone], None] | None = None,
) -> list[ChunkDone]:
    """Run the plan's chunks not yet in ``folder``, writing each as it finishes; the chunks
    run now. A KeyboardInterrupt leaves every finished chunk written."""
    have = folder.done()
    jobs = [job for job in plan.jobs() if job.index not in have]
    ran: list[ChunkDone] = []
    in_process = scheduler is None and plan.all_batched()
    with chunk_results(jobs, scheduler, workers, in_process) as finished:
        for done in finished:
            folder.write_chunk(done)
            ran.append(done)
            if on_chunk is not None:
                on_chunk(done)
    return ran
