"""`flycamd benchmark`: replay annotated clips through trackers, write results, print the summary table."""

from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import yaml

from flycamd.errors import FlycamError

logger = logging.getLogger(__name__)

DEMO_OUT = "flycamd-demo"
DEFAULT_OUT = "flycamd-benchmark"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `flycamd benchmark`."""
    parser.add_argument("inputs", nargs="*", metavar="CLIP_OR_SUITE",
                        help="clips (video + ground truth, or a sequence folder), suite YAML files, or "
                             "folders holding clips")
    parser.add_argument("--demo", action="store_true",
                        help="benchmark the built-in synthetic clip (no files needed)")
    parser.add_argument("--trackers", default=None,
                        help="comma-separated tracker names (default: every tracker usable here; "
                             "see `flycamd trackers`)")
    parser.add_argument("--res", default="native",
                        help="comma-separated evaluated widths in pixels or 'native' (default: native); "
                             "aspect ratio kept, ground truth scaled")
    parser.add_argument("--upscale", action="store_true",
                        help="also evaluate widths larger than a clip's own (skipped by default)")
    parser.add_argument("--protocol", default="onepass",
                        help="onepass (init once on the first visible frame, never re-init; default), "
                             "reinit (re-initialise after a failure, VOT-style), realtime (a bare tracker on "
                             "a simulated clock: it sees only the frames it keeps up with) or pipeline (the "
                             "daemon's own tracker loop and detector on a simulated clock)")
    parser.add_argument("--config", default=None, metavar="FILE.yaml",
                        help="pipeline: the daemon config (its schema; default: the daemon's defaults); "
                             "--param SECTION.KEY=VALUE overrides a key of it, "
                             "e.g. reinit.verify_interval_s=0.5")
    parser.add_argument("--cost", default="table",
                        help="pipeline/realtime: time of a tracker call and a detection on the simulated "
                             "machine: table (per-model defaults, the default), measured, or items "
                             "tracker=25ms,detector=40ms,scale=2; jitter=0.5,seed=3 varies each "
                             "detection's cost by up to +-50%% (seeded: reproducible)")
    parser.add_argument("--fps", type=float, default=None,
                        help="pipeline/realtime: frame rate of the simulated source "
                             "(default: each clip's own)")
    parser.add_argument("--no-select", action="store_true",
                        help="pipeline: no target selection; the daemon acquires the target by itself")
    parser.add_argument("--runs", type=int, default=1,
                        help="runs per (clip, resolution, tracker) (default 1)")
    parser.add_argument("--param", action="append", default=[], metavar="TRACKER.KEY=VALUE",
                        help="tracker parameter, e.g. vit.score_threshold=0.3 (repeatable)")
    parser.add_argument("--out", default=None,
                        help=f"output folder (default ./{DEFAULT_OUT}, or ./{DEMO_OUT} with --demo)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="parallel single-threaded jobs (default: number of CPUs)")
    parser.add_argument("--scheduler", default=None, metavar="local:N|tcp://HOST:PORT",
                        help="run the jobs on Dask instead of --jobs processes: 'local:N' starts a "
                             "LocalCluster of N single-threaded workers, tcp://HOST:8786 uses a running "
                             "scheduler (OUT must then be a folder every worker can read and write; "
                             "needs the dask extra)")
    parser.add_argument("--report", action="store_true",
                        help="also write OUT/report.html, one self-contained page viewable offline")
    parser.add_argument("--t-iou", type=float, default=0.4, help="IoU threshold T_iou (default 0.4)")
    parser.add_argument("--t-dist", type=float, default=0.1,
                        help="relative centre distance threshold T_dist (default 0.1)")
    parser.add_argument("--videos", action="store_true", help="write an overlay video per run to OUT/videos/")
    parser.add_argument("--keep-frames", action="store_true",
                        help="keep the decoded frame files in OUT/.frames (deleted when done by default)")
    parser.add_argument("--force", action="store_true", help="recompute runs that are in the cache")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


# --- argument checks --------------------------------------------------------------------------------


def split_daemon_params(items: list[str]) -> tuple[list[str], list[tuple[str, Any]]]:
    """(tracker parameters, daemon config overrides): items whose first part is a config section."""
    from benchmark.pipeline import DAEMON_SECTIONS

    tracker_items, overrides = [], []
    for item in items:
        key, sep, raw = item.partition("=")
        if sep and key.partition(".")[0] in DAEMON_SECTIONS:
            try:
                value = yaml.safe_load(raw)
            except yaml.YAMLError:
                value = raw
            overrides.append((key, value))
        else:
            tracker_items.append(item)
    return tracker_items, overrides


def make_protocol(args: argparse.Namespace, overrides: list[tuple[str, Any]]) -> Any:
    """The --protocol with its options (--config, --param overrides, --cost, --fps, --no-select)."""
    from benchmark.replay import get_protocol

    timed = args.protocol in ("pipeline", "realtime")
    if not timed and (args.config or overrides or args.fps or args.no_select or args.cost != "table"):
        raise FlycamError("--config, --cost, --fps, --no-select and daemon --param keys need "
                          "--protocol pipeline (or realtime for --cost/--fps)")
    if args.fps is not None and not args.fps > 0:
        raise FlycamError(f"--fps must be > 0, got {args.fps}")
    if not timed:
        return get_protocol(args.protocol)
    from benchmark.pipeline import Pipeline, Realtime, daemon_config, parse_costs

    costs = parse_costs(args.cost)
    if args.protocol == "realtime":
        if args.config or overrides or args.no_select:
            raise FlycamError("--config, --no-select and daemon --param keys need --protocol pipeline")
        return Realtime(costs=costs, fps=args.fps)
    return Pipeline(config=daemon_config(args.config, overrides), costs=costs, fps=args.fps,
                    select=not args.no_select)


def parse_params(items: list[str], tracker_names: list[str]) -> dict[str, dict[str, Any]]:
    """['vit.score_threshold=0.3'] -> {'vit': {'score_threshold': 0.3}} (values parsed as YAML scalars)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        name_key, sep, raw = item.partition("=")
        name, dot, key = name_key.partition(".")
        if not sep or not dot or not name or not key:
            raise FlycamError(f"--param {item!r}: expected TRACKER.KEY=VALUE, e.g. vit.score_threshold=0.3")
        if name not in tracker_names:
            raise FlycamError(f"--param {item!r}: tracker {name!r} is not in --trackers "
                              f"({', '.join(tracker_names)})")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
        out.setdefault(name, {})[key] = value
    return out


def select_trackers(text: str | None) -> list[str]:
    """Tracker names from --trackers (checked), or every usable tracker."""
    from flycamd import trackers

    if text is None:
        names = [name for name in trackers.specs() if trackers.usable(name)]
        skipped = [name for name in trackers.specs() if name not in names]
        if skipped:
            logger.info("not usable here (model files missing), skipped: %s", ", ".join(skipped))
        return names
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise FlycamError("--trackers: no tracker named; e.g. --trackers csrt,kcf")
    for name in names:
        trackers.get_spec(name)  # unknown names raise the one-line error listing the known ones
    return list(dict.fromkeys(names))


def _check_numbers(args: argparse.Namespace) -> None:
    if args.jobs < 1:
        raise FlycamError(f"--jobs must be >= 1, got {args.jobs}")
    if args.runs < 1:
        raise FlycamError(f"--runs must be >= 1, got {args.runs}")
    if not 0.0 <= args.t_iou <= 1.0:
        raise FlycamError(f"--t-iou must be in [0, 1], got {args.t_iou}")
    if not args.t_dist > 0.0:
        raise FlycamError(f"--t-dist must be > 0, got {args.t_dist}")
    if args.scheduler is not None:
        from benchmark.dask_executor import parse_scheduler

        parse_scheduler(args.scheduler)


def load_clips(args: argparse.Namespace) -> list[Any]:
    """The clips to benchmark: the synthetic one for --demo, else the inputs."""
    if args.demo:
        if args.inputs:
            raise FlycamError("--demo takes no clips; give either --demo or CLIP_OR_SUITE paths")
        from benchmark.demo import demo_clip

        return [demo_clip()]
    if not args.inputs:
        raise FlycamError("no clips given: name clips, suite files or folders of clips, or use --demo")
    from benchmark.datasets import resolve_inputs
    from benchmark.datasets.clip import deferred_counting

    # A cluster's workers reopen the clips by path: make the paths independent of this working directory.
    inputs = [os.path.abspath(p) for p in args.inputs] if getattr(args, "scheduler", None) else args.inputs
    # A video's frames not yet counted are counted by their one decode into the frame store, which checks
    # them against the ground truth's rows (the same one-line error as when opening).
    with deferred_counting():
        clips = resolve_inputs(inputs)
    if not clips:
        raise FlycamError(f"no clips found in {', '.join(args.inputs)}")
    return clips


# --- progress ---------------------------------------------------------------------------------------


class ProgressBar:
    """A progress bar on a stream: redrawn in place on a terminal, a line per 10 % otherwise."""

    def __init__(self, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.stream = stream
        self.width = width
        self.tty = stream.isatty()
        self._start = time.perf_counter()
        self._first_done: int | None = None
        self._last_decile = -1

    def __call__(self, done: int, total: int, label: str) -> None:
        """Show that `done` of `total` runs are finished, the latest being `label`."""
        if self._first_done is None:
            self._first_done, self._start = done, time.perf_counter()
        elapsed = time.perf_counter() - self._start
        computed = done - self._first_done
        eta = elapsed / computed * (total - done) if computed else None
        frac = done / total if total else 1.0
        filled = int(round(frac * self.width))
        text = (f"benchmark [{'#' * filled}{'.' * (self.width - filled)}] {done}/{total} runs "
                f"{_clock(elapsed)} eta {_clock(eta)}  {label}")
        if self.tty:
            self.stream.write("\r" + text[:150].ljust(150))
            if done == total:
                self.stream.write("\n")
        else:
            decile = int(frac * 10)
            if decile != self._last_decile or done == total:
                self._last_decile = decile
                self.stream.write(text + "\n")
        self.stream.flush()


def _clock(seconds: float | None) -> str:
    if seconds is None:
        return "--:--"
    m, s = divmod(int(round(seconds)), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m}:{s:02d}"


# --- main -------------------------------------------------------------------------------------------


def main(args: argparse.Namespace) -> int:
    """Run the benchmark, write its outputs, print the summary table and where the time went."""
    start = time.perf_counter()
    from benchmark.datasets import facts
    from benchmark.runner import BenchmarkConfig, parse_resolutions, run_benchmark

    _check_numbers(args)
    resolutions = parse_resolutions(args.res)
    tracker_items, overrides = split_daemon_params(args.param)
    protocol = make_protocol(args, overrides)
    if args.protocol == "pipeline" and args.trackers is None:
        names = [protocol.config.tracker.name]  # the config's tracker
    else:
        names = select_trackers(args.trackers)
    if not names:
        raise FlycamError("no usable tracker: see `flycamd trackers` "
                          "(set FLYCAMD_MODELS for the DNN trackers)")
    params = parse_params(tracker_items, names)
    clips = load_clips(args)
    facts.save()
    out_dir = Path(args.out or (DEMO_OUT if args.demo else DEFAULT_OUT))
    config = BenchmarkConfig(trackers=names, out_dir=out_dir, resolutions=resolutions, protocol=protocol,
                             tracker_params=params, runs=args.runs, t_iou=args.t_iou, t_dist=args.t_dist,
                             jobs=args.jobs, videos=args.videos, upscale=args.upscale,
                             keep_frames=args.keep_frames, force=args.force, scheduler=args.scheduler)
    progress = None if args.no_progress else ProgressBar(sys.stderr)
    plotter: list[Any] = []

    def start_plotter() -> None:
        """There are runs to compute: let matplotlib load in a child process meanwhile."""
        if importlib.util.find_spec("matplotlib") is not None:
            from benchmark.plot_worker import PlotWorker

            plotter.append(PlotWorker())

    try:
        result = run_benchmark(clips, config, progress, on_compute=start_plotter)
    except BaseException as exc:
        if plotter:
            plotter[0].close()
        if isinstance(exc, KeyboardInterrupt):
            print(f"interrupted; finished runs are cached in {config.cache_dir}: run the same command to "
                  "resume", file=sys.stderr)
        raise
    for job, reason in result.failures:
        print(f"error: run {job.label} failed (clip {job.clip.path}, tracker {job.tracker}): {reason}",
              file=sys.stderr)
    if not result.jobs and not result.failures:
        raise FlycamError(f"nothing to run: every --res width is above the clips' own ({args.res}); "
                          "add 'native' or --upscale")
    if not result.jobs:
        raise FlycamError(f"every run failed ({len(result.failures)}); see the errors above")
    reports_start = time.perf_counter()
    written, table, differing = write_outputs(config, result, clips, report=args.report,
                                              plotter=plotter[0] if plotter else None)
    facts.save()
    reports_s = time.perf_counter() - reports_start
    if differing:
        print(f"warning: repeated runs gave different trajectories (nondeterministic): {', '.join(differing)}"
              " (n_differ in the summaries, the spread in summary_*.csv)", file=sys.stderr)
    n_errors = sum(len(r["errors"]) for r in result.records)
    if n_errors:
        print(f"warning: {n_errors} tracker errors were recorded as failures (see results.json runs[].extra)",
              file=sys.stderr)
    print(table, end="" if table.endswith("\n") else "\n")
    if args.trackers is None and args.protocol != "pipeline":
        from flycamd import trackers

        skipped = [name for name in trackers.specs() if name not in names]
        if skipped:
            print(f"\nnot usable here (model files missing; see `flycamd trackers`): {', '.join(skipped)}")
    t = result.timings
    where = f"scheduler {config.scheduler}" if config.scheduler else f"{config.jobs} job(s)"
    print(f"\ntime: decode {t.get('decode_s', 0.0):.2f} s, replay {t.get('replay_s', 0.0):.2f} s "
          f"(summed over workers), scoring {t.get('scoring_s', 0.0):.2f} s, reports {reports_s:.2f} s; "
          f"whole command {time.perf_counter() - start:.2f} s")
    failed = f", {len(result.failures)} FAILED" if result.failures else ""
    print(f"{len(result.jobs)} runs ({result.n_computed} computed, {result.n_cached} from cache{failed}) on "
          f"{len(clips)} clip(s) in {result.wall_s:.1f} s with {where}; "
          f"results in {out_dir.resolve()}/ ({', '.join(written)})")
    return 1 if result.failures else 0


def write_outputs(config: Any, result: Any, clips: list[Any], report: bool = False,
                  plotter: Any = None) -> tuple[list[str], str, list[str]]:
    """Every output file of a finished benchmark: (names written, for the final line; terminal table;
    jobs whose repeated runs differ). The plots go first, so that a `plotter` draws them while the
    other files are written."""
    from benchmark import outputs

    # Summaries group runs by the --res entry that produced them (the study's resolution groups);
    # results.csv keeps the evaluated width.
    rows = [outputs.result_row(r) for r in result.records]
    grouped = outputs.summary_rows(result, rows)
    try:
        table, pngs = outputs.write_reports(config.out_dir, grouped, result.records, plotter)
        from benchmark.coverage_table import write_coverage_table

        table = table.rstrip("\n") + "\n" + write_coverage_table(config.out_dir, rows, result.records)
        meta = outputs.metadata(config, result, clips)
        outputs.write_results(config.out_dir, result, meta)
        outputs.write_trajectories(config.out_dir, result)
        if report:
            from benchmark import html_report

            html_report.write_report(config.out_dir, clips)
    finally:
        if plotter is not None:
            plotter.wait()
    written = ["results.csv", "results.json", "summary_*.md/.csv", "summary_coverage.md", *pngs,
               "trajectories/"]
    if config.videos:
        written.append("videos/")
    if report:
        written.insert(0, "report.html")
    return written, table, outputs.differing_runs(grouped)
