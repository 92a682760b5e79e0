"""``uwmap sweep``: one mission over a grid of link settings x strategies x seeds.

Each cell is a ``uwmap run`` of its own (a child process, its output in the cell's
``run.log``), several at once; the sweep reads every cell's ``metrics.json`` and writes
``sweep.json``, ``sweep.md`` and four plots. The grid, the gain and the table are in
``sweep`` (pure), the paired comparison in ``sweep_compare`` (pure), the plots in
``sweep_plots``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from uwmap.common.cli_args import add_mission_args
from uwmap.common.errors import (
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    UsageError,
    exit_codes_epilog,
)
from uwmap.common.run_layout import (
    METRICS_FILE,
    MISSION_FILE,
    RUN_LOG_FILE,
    SWEEP_BYTES_PLOT,
    SWEEP_FILE,
    SWEEP_LOSS_PLOT,
    SWEEP_RATE_PLOT,
    SWEEP_TABLE_FILE,
    SWEEP_TIME_PLOT,
    sweep_cell_dir,
)
from uwmap.launch import sweep as grid
from uwmap.launch import sweep_compare as compare
from uwmap.launch.children import Child, ProcessGroup, stop_children, uwmap_argv
from uwmap.launch.progress import StatusLine

MEMORY_PER_RUN_BYTES = 1.5e9  # a run of the paper mission holds about 1.1 GB in 7 processes
STOP_GRACE_S = 40.0  # a cell's `uwmap run` gives each of its own signals 10 s
POLL_S = 0.2
TAIL_LINES = 15
PLOTS = (SWEEP_RATE_PLOT, SWEEP_LOSS_PLOT, SWEEP_BYTES_PLOT, SWEEP_TIME_PLOT)

EPILOG = """the grid:
  The link settings are every --rates crossed with every --loss, plus one setting per
  --outage at the mission's own rate and loss: the channel of the mission's first two
  robots silent for SECONDS from START (default: at 40% of the mission's steps). Every
  setting runs with every --strategies on every seed (seed s sets link.seed and
  camera.seed to s), each strategy on that link as it is (full too: limited). Each seed
  also runs the gain's two references, whatever is asked: none, and full on an unlimited
  link, both at the mission's rate, lossless and without outages. The cooperation gain of
  a cell is g = (E_none - E) / (E_none - E_full) with its own seed's references (E: mean
  position error; 0 = no better than no communication, 1 = as good as full on a perfect
  link). The user's --set overrides apply to every cell, before the cell's own.
  The paired comparison: on every setting, each strategy's error over the --baseline's
  (default multi, when it runs) on the same seed, and the mean of those ratios.

outputs:
  DIR/cells/<setting>_<strategy>_s<seed>/   each cell: a `uwmap run` folder and run.log
  DIR/sweep.json, sweep.md                  every cell; mean/std over seeds, gain per seed,
                                            the paired comparison
  DIR/sweep_rate.png, sweep_loss.png        error against rate (log) and against loss
  DIR/sweep_bytes.png, sweep_time.png       error against bytes sent, against mission time
  A failed cell does not stop the sweep. Run again with the same --out to resume: cells
  whose metrics.json exists are not run again.

""" + exit_codes_epilog(
    {
        EXIT_OK: "every cell ran; DIR holds the table and the plots",
        EXIT_FAILURE: "some cell failed (marked in the table; its run.log is kept)",
        EXIT_USAGE: None,
        EXIT_INTERRUPTED: "interrupted: the cells running were stopped; what finished is written",
    }
)


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo, where there is one."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def default_jobs() -> int:
    """Half the CPUs (each run is about 6 busy processes), at most one run per
    MEMORY_PER_RUN_BYTES of available memory, at least 1."""
    jobs = (os.cpu_count() or 2) // 2
    memory = available_memory_bytes()
    if memory is not None:
        jobs = min(jobs, int(memory // MEMORY_PER_RUN_BYTES))
    return max(1, jobs)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_mission_args(parser)
    parser.add_argument(
        "--rates",
        default=grid.DEFAULT_RATES,
        metavar="BPS,...",
        help=f"link rates per channel, bit/s (default: {grid.DEFAULT_RATES})",
    )
    parser.add_argument(
        "--loss",
        default=grid.DEFAULT_LOSS,
        metavar="MODEL,...",
        help="loss models, each crossed with every rate: none, bernoulli:P, gilbert_elliott "
        "(the mission's parameters) or gilbert_elliott:GOOD_TO_BAD:BAD_TO_GOOD:LOSS_BAD "
        f"(default: {grid.DEFAULT_LOSS})",
    )
    parser.add_argument(
        "--outage",
        action="append",
        default=[],
        metavar="SECONDS[@START]",
        help="one more link setting, at the mission's rate: the first two robots' channel "
        "silent for SECONDS from START mission seconds (default: at 40%% of the mission); "
        "repeatable",
    )
    parser.add_argument(
        "--strategies",
        default=grid.DEFAULT_STRATEGIES,
        metavar="NAME,...",
        help="strategies run on every link setting (default: multi; none and full always "
        "run once per seed as the gain's references)",
    )
    parser.add_argument(
        "--baseline",
        metavar="NAME",
        help="strategy the others are compared with, paired by seed (one of --strategies; "
        f"default: {compare.DEFAULT_BASELINE} when it runs)",
    )
    parser.add_argument(
        "--seeds",
        default=grid.DEFAULT_SEEDS,
        metavar="N|S,S,...",
        help="N: seeds 0 to N-1; a list: those seeds; seed s sets link.seed and camera.seed "
        f"(default: {grid.DEFAULT_SEEDS})",
    )
    parser.add_argument(
        "--jobs",
        metavar="N",
        help=f"cells run at once (default here: {default_jobs()}: half the CPUs, at most one "
        f"per {MEMORY_PER_RUN_BYTES / 1e9:g} GB of available memory)",
    )
    parser.add_argument(
        "--out", type=Path, metavar="DIR", help="sweep folder (default: runs/<time>-sweep)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def _parse_jobs(text: str | None) -> int:
    if text is None:
        return grid.parse_jobs(None, default_jobs())
    try:
        value = int(text)
    except ValueError:
        raise UsageError(f"--jobs {text!r}: expected a whole number") from None
    return grid.parse_jobs(value, default_jobs())


@dataclass(frozen=True)
class Flags:
    rates: list[float]
    losses: list[grid.LossSpec]
    outages: list[grid.OutageSpec]
    strategies: list[str]
    seeds: list[int]
    jobs: int
    baseline: str | None


def parse_flags(args: argparse.Namespace) -> Flags:
    """Every sweep flag read, or a UsageError naming the one that is wrong."""
    from uwmap.mission.model import STRATEGY_NAMES

    strategies = grid.parse_strategies(args.strategies, STRATEGY_NAMES)
    return Flags(
        rates=grid.parse_rates(args.rates),
        losses=grid.parse_losses(args.loss),
        outages=grid.parse_outages(args.outage),
        strategies=strategies,
        seeds=grid.parse_seeds(args.seeds),
        jobs=_parse_jobs(args.jobs),
        baseline=compare.choose_baseline(args.baseline, strategies),
    )


def _mission_argument(mission: str | None) -> str | None:
    """``--mission`` as each cell's ``uwmap run`` is given it: a file by its absolute path
    (the cells run elsewhere), a built-in mission by its name."""
    from uwmap.mission.loading import builtin_missions

    if mission is None:
        return None
    path = Path(mission)
    if not path.exists() and mission in builtin_missions():
        return mission
    return str(path.resolve())


def run(args: argparse.Namespace) -> int:
    from uwmap.launch.run import default_out_dir
    from uwmap.mission.loading import load_mission
    from uwmap.mission.paths import mission_paths, mission_steps

    flags = parse_flags(args)
    memory = available_memory_bytes()
    if memory is not None and flags.jobs * MEMORY_PER_RUN_BYTES > memory:
        print(
            f"uwmap sweep: warning: {flags.jobs} runs at once may need about "
            f"{flags.jobs * MEMORY_PER_RUN_BYTES / 1e9:.1f} GB; {memory / 1e9:.1f} GB is available",
            file=sys.stderr,
        )
    base = load_mission(args.mission, args.overrides)
    steps = mission_steps(list(mission_paths(base).values()), base.clock.max_steps)
    facts = grid.MissionFacts.from_mission(base, steps)
    settings = grid.link_settings(facts, flags.rates, flags.losses, flags.outages)
    cells = grid.expand_grid(facts, settings, flags.strategies, flags.seeds)
    # every cell's mission, validated before anything runs (a bad one is exit 2)
    cell_sets = {cell.name: grid.cell_overrides(cell, facts) for cell in cells}
    missions = {
        cell.name: load_mission(args.mission, [*args.overrides, *cell_sets[cell.name]])
        for cell in cells
    }
    out_dir = Path(args.out) if args.out is not None else default_out_dir("sweep")
    mission_arg = _mission_argument(args.mission)

    sweep = Sweep(
        out_dir=out_dir,
        facts=facts,
        header=_header(args, flags, facts, out_dir, settings, cells),
        settings={s.token: s.describe(facts) for s in [grid.reference_setting(facts), *settings]},
        records=[_record(cell, out_dir, cell_sets[cell.name]) for cell in cells],
    )
    todo = sweep.plan(missions)
    skipped = len(cells) - len(todo)
    if skipped:
        print(
            f"uwmap sweep: resuming in {out_dir}: {skipped} of {len(cells)} cells already have "
            f"their {METRICS_FILE}, not run again",
            file=sys.stderr,
        )
    sweep.write()

    def argv_of(index: int) -> list[str]:
        record = sweep.records[index]
        mission = ["--mission", mission_arg] if mission_arg else []
        sets = [item for value in [*args.overrides, *record["set"]] for item in ("--set", value)]
        folder = str(out_dir / record["folder"])
        return uwmap_argv("run", "--quiet", "--no-recording", "--out", folder, *mission, *sets)

    progress = SweepProgress(len(todo), f"sweep {facts.name}", enabled=not args.quiet)
    interrupted = run_cells(sweep, todo, argv_of, jobs=flags.jobs, progress=progress)
    sweep.write(interrupted=interrupted, plots=True)
    tally = grid.counts(sweep.records)
    print(
        f"sweep: {tally['cells']} cells: {tally[grid.DONE]} ran, {tally[grid.SKIPPED]} done "
        f"earlier, {tally[grid.FAILED]} failed, {tally['not_run']} not run"
    )
    print(f"table: {out_dir / SWEEP_TABLE_FILE}")
    if interrupted:
        return EXIT_INTERRUPTED
    if tally[grid.FAILED]:
        failed = [r["cell"] for r in sweep.records if r["status"] == grid.FAILED]
        print(
            f"uwmap sweep: error: {len(failed)} cells failed: {', '.join(failed)}", file=sys.stderr
        )
        return EXIT_FAILURE
    return EXIT_OK


def _header(
    args: argparse.Namespace,
    flags: Flags,
    facts: grid.MissionFacts,
    out_dir: Path,
    settings: list[grid.LinkSetting],
    cells: list[grid.Cell],
) -> dict[str, Any]:
    """The arguments, the mission and the grid, as sweep.json starts."""
    return {
        "command": "sweep",
        "mission": {
            "name": facts.name,
            "file": args.mission,
            "overrides": list(args.overrides),
            "rate_bps": facts.rate_bps,
            "robots": list(facts.robot_ids),
            "steps": facts.steps,
            "step_s": facts.step_s,
            "loss": dict(facts.loss),
            "outages": [dict(o) for o in facts.outages],
        },
        "arguments": {
            "rates": flags.rates,
            "loss": [loss.text for loss in flags.losses],
            "outage": list(args.outage),
            "strategies": flags.strategies,
            "seeds": flags.seeds,
            "jobs": flags.jobs,
            "baseline": flags.baseline,
            "out": str(out_dir),
        },
        "grid": {
            "settings": [s.token for s in settings],
            "strategies": flags.strategies,
            "references": list(grid.REFERENCES),
            "seeds": flags.seeds,
            "cells": len(cells),
            "gain": "(E_none - E) / (E_none - E_full), paired by seed",
            "baseline": flags.baseline,
        },
    }


def _record(cell: grid.Cell, out_dir: Path, sets: list[str]) -> dict[str, Any]:
    folder = sweep_cell_dir(out_dir, cell.name).relative_to(out_dir)
    return {
        "cell": cell.name,
        "kind": cell.setting.kind,
        "setting": cell.setting.token,
        "strategy": cell.strategy,
        "seed": cell.seed,
        "folder": str(folder),
        "set": sets,
        "status": grid.PENDING,
        "exit_code": None,
        "wall_s": None,
        "error": None,
        "log_tail": None,
        "figures": None,
    }


def _first_difference(a: Any, b: Any, key: str = "") -> str | None:
    """The dotted key where two mission trees first differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            found = _first_difference(a.get(k), b.get(k), f"{key}.{k}" if key else k)
            if found is not None:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            found = _first_difference(x, y, f"{key}.{i}")
            if found is not None:
                return found
        return None
    return None if a == b else (key or "mission")


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _write_atomic(path: Path, text: str) -> None:
    partial = path.with_name(path.name + ".part")
    partial.write_text(text, encoding="utf-8")
    os.replace(partial, path)


@dataclass
class Sweep:
    """The sweep folder and what is known of every cell."""

    out_dir: Path
    facts: grid.MissionFacts
    header: dict[str, Any]
    settings: dict[str, dict[str, Any]]
    records: list[dict[str, Any]]

    def folder(self, index: int) -> Path:
        return self.out_dir / self.records[index]["folder"]

    def plan(self, missions: dict[str, Any]) -> list[int]:
        """The cells to run: those without a metrics.json. A cell that has one is skipped
        if it ran this very mission; one that ran another is a UsageError (another --out)."""
        from uwmap.common.errors import MissionError
        from uwmap.mission.loading import load_mission

        todo = []
        for index, record in enumerate(self.records):
            folder = self.folder(index)
            metrics_path = folder / METRICS_FILE
            if not metrics_path.exists():
                todo.append(index)
                continue
            metrics = _read_json(metrics_path)
            if metrics is None:  # cut short while written: run it again
                metrics_path.unlink(missing_ok=True)
                todo.append(index)
                continue
            expected = missions[record["cell"]].model_dump(mode="json")
            try:
                ran = load_mission(folder / MISSION_FILE).model_dump(mode="json")
            except MissionError:
                ran = None
            if ran != expected:
                where = (
                    "its mission.toml is unreadable"
                    if ran is None
                    else (f"{_first_difference(ran, expected)} differs")
                )
                raise UsageError(
                    f"{folder} holds a finished run of another mission ({where}); "
                    "give another --out"
                )
            record.update(status=grid.SKIPPED, exit_code=0, figures=grid.cell_figures(metrics))
        return todo

    def finished(self, index: int, code: int, wall_s: float, child: Child | None) -> None:
        """Record how cell ``index`` ended (``code`` None: it was stopped)."""
        record = self.records[index]
        record.update(exit_code=code, wall_s=wall_s)
        metrics = _read_json(self.folder(index) / METRICS_FILE) if code == 0 else None
        if code == 0 and metrics is not None:
            record.update(status=grid.DONE, figures=grid.cell_figures(metrics))
            return
        record["status"] = grid.FAILED
        if code == 0:
            record["error"] = f"exited 0 but left no readable {METRICS_FILE}"
        else:
            record["error"] = f"exit code {code}"
        if child is not None:
            record["log_tail"] = ProcessGroup.tail(child, TAIL_LINES)

    @property
    def baseline(self) -> str | None:
        return self.header.get("grid", {}).get("baseline")

    def payload(self, *, interrupted: bool) -> tuple[dict[str, Any], list, list, dict]:
        records = grid.with_gains(self.records)
        aggregates = compare.with_series(grid.aggregate(records), records)
        comparison = compare.paired_comparison(records, self.baseline)
        references = {
            str(seed): errors for seed, errors in sorted(grid.reference_errors(records).items())
        }
        data = {
            **self.header,
            "link_settings": self.settings,
            "references": references,
            "counts": grid.counts(records),
            "interrupted": interrupted,
            "cells": records,
            "aggregates": aggregates,
            "paired_comparison": comparison,
        }
        return data, records, aggregates, comparison

    def write(self, *, interrupted: bool = False, plots: bool = False) -> None:
        """sweep.json and sweep.md as things stand; with ``plots``, the pictures too."""
        data, records, aggregates, comparison = self.payload(interrupted=interrupted)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        _write_atomic(self.out_dir / SWEEP_FILE, json.dumps(data, indent=2) + "\n")
        names = PLOTS if plots else ()
        table = grid.markdown_table(
            self.facts,
            self.settings,
            aggregates,
            records,
            plots=names,
            interrupted=interrupted,
            sections=compare.comparison_markdown(comparison, self.settings),
        )
        _write_atomic(self.out_dir / SWEEP_TABLE_FILE, table)
        if plots:
            self.plot(aggregates, records)

    def plot(self, aggregates: list, records: list) -> None:
        from uwmap.launch import sweep_plots as P

        references = grid.reference_means(records)
        seeds = len({record["seed"] for record in records})
        title = f"sweep of mission {self.facts.name}, {seeds} seed{'s' if seeds > 1 else ''}"
        for plot, name in (
            (P.plot_error_vs_rate, SWEEP_RATE_PLOT),
            (P.plot_error_vs_loss, SWEEP_LOSS_PLOT),
        ):
            plot(self.out_dir / name, aggregates, self.settings, references, title)
        P.plot_error_vs_bytes(
            self.out_dir / SWEEP_BYTES_PLOT, aggregates, records, self.settings, title
        )
        P.plot_error_vs_time(self.out_dir / SWEEP_TIME_PLOT, aggregates, self.settings, title)


# --- running the cells -----------------------------------------------------------------


@dataclass
class _Running:
    index: int
    group: ProcessGroup
    child: Child
    started: float


class _Interrupts:
    """The sweep's SIGINT/SIGTERM handler: a KeyboardInterrupt, held back while a child
    is being started and recorded."""

    def __init__(self) -> None:
        self._deferring = False
        self._pending = False

    def __call__(self, signum: int, frame: object) -> None:
        if self._deferring:
            self._pending = True
            return
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        self._deferring = True
        try:
            yield
        finally:
            self._deferring = False
        if self._pending:
            self._pending = False
            raise KeyboardInterrupt


@contextlib.contextmanager
def _signals(handler: Callable | int) -> Iterator[None]:
    """SIGINT and SIGTERM handled by ``handler`` in the block (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def run_cells(
    sweep: Sweep,
    todo: list[int],
    argv_of: Callable[[int], list[str]],
    *,
    jobs: int,
    progress: SweepProgress,
) -> bool:
    """Run the cells ``todo``, ``jobs`` at once, recording each as it ends; True if a
    SIGINT or SIGTERM stopped the sweep (the running cells are stopped, and recorded as
    interrupted)."""
    if not todo:
        return False
    pending = deque(todo)
    running: list[_Running] = []
    done = failed = 0
    changed = True
    interrupts = _Interrupts()
    try:
        with _signals(interrupts):
            while pending or running:
                while pending and len(running) < jobs:
                    index = pending.popleft()
                    group = ProcessGroup(sweep.folder(index))
                    with interrupts.deferred():  # a started child is always in `running`
                        child = group.start(Path(RUN_LOG_FILE).stem, argv_of(index))
                        running.append(_Running(index, group, child, time.monotonic()))
                    changed = True
                if changed:
                    progress.update(done, failed, len(running))
                    changed = False
                time.sleep(POLL_S)
                for cell in [c for c in running if c.child.returncode is not None]:
                    running.remove(cell)
                    code = cell.child.returncode
                    sweep.finished(cell.index, code, time.monotonic() - cell.started, cell.child)
                    done += 1
                    changed = True
                    record = sweep.records[cell.index]
                    if record["status"] == grid.FAILED:
                        failed += 1
                        progress.note(
                            f"uwmap sweep: cell {record['cell']} failed ({record['error']}); "
                            f"see {sweep.folder(cell.index) / RUN_LOG_FILE}"
                        )
                    sweep.write()
            progress.update(done, failed, 0)
    except KeyboardInterrupt:
        progress.note(f"uwmap sweep: interrupted; stopping {len(running)} running cells")
        with _signals(signal.SIG_IGN):
            _stop(running)
            for cell in running:
                record = sweep.records[cell.index]
                sweep.finished(
                    cell.index, cell.child.returncode, time.monotonic() - cell.started, cell.child
                )
                record.update(status=grid.INTERRUPTED, error="stopped by the sweep's interrupt")
        return True
    finally:
        progress.finish()
    return False


def _stop(running: list[_Running], grace_s: float = STOP_GRACE_S) -> None:
    """SIGINT every running cell (its `uwmap run` stops its own processes), then SIGTERM,
    then SIGKILL, each after a grace time; all of them at once."""
    stop_children([cell.child for cell in running], grace_s)


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds // 60 % 60:02d}m"


class SweepProgress(StatusLine):
    """``cell k/K done``, failures, elapsed and eta on the sweep's status line."""

    def __init__(
        self, total: int, label: str, stream: TextIO | None = None, *, enabled: bool = True
    ) -> None:
        super().__init__(label, stream, enabled=enabled)
        self.total = max(1, total)

    def line(self, done: int, failed: int, running: int, elapsed_s: float) -> str:
        eta = _duration(elapsed_s / done * (self.total - done)) if done else "?"
        failures = f", {failed} failed" if failed else ""
        return (
            f"{self.label} {self.bar(done / self.total)} cell {done}/{self.total} "
            f"done{failures}, {running} running  elapsed {_duration(elapsed_s)}  eta {eta}"
        )

    def update(self, done: int, failed: int, running: int) -> None:
        if self.enabled:
            line = self.line(done, failed, running, time.monotonic() - self.started)
            self.show(done / self.total, line)
