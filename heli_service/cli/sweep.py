"""``heli sweep``: a grid or random sample of scenarios × variants, on all cores or on Dask."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from heli_service.cli.common import (
    EXIT_INTERRUPTED,
    ConfigOpt,
    DurationOpt,
    JsonOpt,
    LawOpt,
    SetOpt,
    err,
    experiment_config,
    fmt,
    laws_with,
    out,
    say_note,
)
from heli_service.errors import ConfigError

if TYPE_CHECKING:  # the sweep's modules load once a sweep runs
    from heli_service.sweep.engine import ChunkDone
    from heli_service.sweep.schedule import Plan, SweepDir

VaryOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--vary",
        help="KEY=SPEC: a scalar config key or x0.pitch/x0.yaw/x0.pitch_rate/x0.yaw_rate; "
        "SPEC a:b:n (n points from a to b) or a,b,c. Repeat for more keys.",
    ),
]


def _say_uncompiled(names: list[str]) -> None:
    """One line per plain-Python plug-in law of the sweep: what a sample of it costs here,
    beside the seed's compiled law."""
    from heli_service import plugin

    slow = [
        found
        for name in names
        if name not in plugin.builtin_names() and not (found := plugin.find(name)).compiled
    ]
    if not slow:
        return
    from heli_service.compiled import cost_per_sample_s

    seed_s = cost_per_sample_s()
    for law in slow:
        cost = cost_per_sample_s(law, samples=500)
        say_note(
            f"law {law.name!r} is plain Python (its step is not a numba function): "
            f"{cost * 1e6:.0f} µs per sample here, {cost / seed_s:.0f}× the seed's compiled "
            "law; the sweep runs it as it is"
        )


def sweep(
    out_dir: Annotated[Path, typer.Option("--out", help="Folder of the sweep's files.")],
    vary: VaryOpt = None,
    config_file: ConfigOpt = None,
    set_: SetOpt = None,
    random: Annotated[
        int | None, typer.Option("--random", help="N scenarios drawn uniformly in each a:b.")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the --random draws.")] = 0,
    variants: Annotated[
        str | None,
        typer.Option(
            "--variants",
            help="Laws to run, e.g. ppc,lqr_i,pid (default the seed's three: ppc,no_ppc,classic_ppc).",
        ),
    ] = None,
    duration: DurationOpt = None,
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="A Dask scheduler, tcp://HOST:PORT (default: local)."),
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Local worker processes (default: all cores).")
    ] = None,
    chunk: Annotated[
        int | None,
        typer.Option(
            "--chunk",
            help="Scenario runs per task (default: about 4 tasks per worker, at most 64).",
        ),
    ] = None,
    worst: Annotated[
        int, typer.Option("--worst", help="Worst scenarios per variant kept in sweep.rrd.")
    ] = 2,
    resume: Annotated[
        bool, typer.Option("--resume", help="Finish an interrupted sweep in --out.")
    ] = False,
    law: LawOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Run scenarios × variants; write results.parquet, robustness.png, sweep.rrd; summarise.

    \b
    Examples:
      heli sweep --vary x0.pitch=-0.8:0.8:5 --vary x0.yaw=-3:3:5 --out sweeps/x0
      heli sweep --vary plant.scale.m=0.7:1.3 --random 200 --variants ppc,lqr_i --out sweeps/m
      heli sweep --out sweeps/m --resume
    """
    from heli_service.schema import parse_variants
    from heli_service.sweep.report import finish_sweep
    from heli_service.sweep.schedule import SweepDir, local_workers, make_plan

    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be ≥ 1, got {workers}")
    if chunk is not None and chunk < 1:
        raise ConfigError(f"--chunk must be ≥ 1, got {chunk}")
    if worst < 0:
        raise ConfigError(f"--worst must be ≥ 0, got {worst}")
    folder = SweepDir(out_dir)
    variants, extra = laws_with(variants, law)
    chosen = parse_variants(variants)
    n_workers = workers or local_workers()
    described = None  # --resume with only --out: the stored sweep, as it was planned
    if vary or not resume:
        base = experiment_config(config_file, set_, duration=duration, extra=extra)
        described = make_plan(
            base, vary or [], chosen, random=random, seed=seed, chunk_size=chunk, workers=n_workers
        )
    plan = folder.open(described, resume=resume)
    settle_s = plan.base["run"]["settle_s"]
    if plan.base["run"]["duration_s"] <= settle_s:
        say_note(
            f"runs of {plan.base['run']['duration_s']:g} s end before run.settle_s = "
            f"{settle_s:g} s: outcomes are judged on whole runs (--set run.settle_s=… to change)"
        )
    _say_uncompiled(list(plan.variants))
    start = time.perf_counter()
    ran = _run_with_progress(folder, plan, scheduler, n_workers, out_dir)
    wall_s = time.perf_counter() - start
    ran_samples = sum(int(row["samples"]) for done in ran for row in done.rows)
    document = finish_sweep(folder, plan, worst)
    document["run_now"] = {
        "runs": sum(len(done.rows) for done in ran),
        "samples": ran_samples,
        "wall_s": wall_s,
        "samples_per_s": ran_samples / wall_s if ran and wall_s > 0 else None,
        "where": scheduler or f"{n_workers} local workers",
    }
    if json_out:
        from heli_service.run.result import json_safe

        print(json.dumps(json_safe(document), indent=2))
        return
    _print_summary(document)


def _run_with_progress(
    folder: SweepDir, plan: Plan, scheduler: str | None, workers: int, out_dir: Path
) -> list[ChunkDone]:
    """Run the chunks not done yet under a progress bar; Ctrl-C or SIGTERM keeps the finished
    ones and says how to resume."""
    from heli_service.sweep.schedule import run_pending

    have = folder.done()
    jobs = plan.jobs()
    done_before = sum(len(job.tasks) for job in jobs if job.index in have)
    progress = Progress(
        TextColumn("sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs"),
        TimeRemainingColumn(),
        console=err,
        transient=True,
    )
    _sigterm_interrupts()
    try:
        with progress:
            bar = progress.add_task("sweep", total=len(plan.tasks()), completed=done_before)
            return run_pending(
                folder,
                plan,
                scheduler=scheduler,
                workers=workers,
                on_chunk=lambda done: progress.advance(bar, len(done.rows)),
            )
    except KeyboardInterrupt:
        kept = len(folder.done())
        say_note(
            f"interrupted: {kept} of {len(jobs)} chunks are kept in {folder.chunks}; finish with: "
            f"heli sweep --out {out_dir} --resume"
        )
        raise typer.Exit(EXIT_INTERRUPTED) from None


def _sigterm_interrupts() -> None:
    """SIGTERM ends a sweep as Ctrl-C does: finished chunks kept, workers stopped."""

    def interrupt(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)


def _print_summary(document: dict[str, Any]) -> None:
    table = Table(
        title=f"sweep of {document['scenarios']} scenarios over {', '.join(document['keys'])}",
        title_justify="left",
    )
    for name in ("variant", "runs", "tracked", "degraded", "lost", "infeasible"):
        table.add_column(name, justify="left" if name == "variant" else "right")
    for name in (
        "settled max|e| median [rad]",
        "p95 [rad]",
        "breaches (runs/episodes)",
        "samples/s per core",
    ):
        table.add_column(name, justify="right")
    for variant, line in document["variants"].items():
        outcomes = line["outcomes"]
        settled = line["settled_max_abs_e_rad"]
        breach = line["original_funnel_breaches"]
        rate = line["samples_per_s_per_core"]
        table.add_row(
            variant,
            str(line["runs"]),
            *(str(outcomes[name]) for name in ("tracked", "degraded", "lost", "infeasible")),
            fmt(settled["median"]),
            fmt(settled["p95"]),
            f"{breach['runs']}/{breach['episodes']}" if breach else "n/a (no funnel)",
            f"{rate:,.0f}" if rate else "–",
        )
    out.print(table)
    now = document["run_now"]
    if now["runs"]:
        out.print(
            f"{now['runs']} runs, {now['samples']:,} scenario-samples in {now['wall_s']:.1f} s "
            f"on {now['where']}: {now['samples_per_s']:,.0f} scenario-samples per second"
        )
    files = document["files"]
    out.print(f"results: {files['results']}  map: {files['map']}  recording: {files['recording']}")
