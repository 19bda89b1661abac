"""``formation-bench``: every controller on the same seeded scenarios, one table.

Examples::

    formation-bench                                   # the standard suite
    formation-bench run --quick                       # the same as --quick
    formation-bench list                              # the same as --list
    formation-bench --quick                           # a smoke run, seconds
    formation-bench --controllers vector_field khatib --scenarios saddle_trap
    formation-bench --controllers vf3=vector_field vector_field --param vf3.epsilon=3
    formation-bench --controllers mypkg.ctl:MyController --scenarios triangle
    formation-bench --resume                          # finish an interrupted run
    formation-bench --overwrite                       # replace the results in --out
    formation-bench --backend ray --address auto      # on a Ray cluster
    formation-bench render --controllers vector_field --scenarios paper_exp2
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from formation_env.bench.config import (
    QUICK_EPISODES,
    QUICK_SCENARIOS,
    STANDARD_BATCH_SIZE,
    STANDARD_EPISODES,
    BenchConfig,
    default_workers,
    parse_assignment,
    parse_controller,
)
from formation_env.bench.layout import MARKER, RESULT_FILES

__all__ = ["main", "build_parser"]

DEFAULT_FPS = 25
"""Video frames per second of ``--render``."""
DEFAULT_SPEED = 4.0
"""Simulated seconds per video second of ``--render``."""


WORKERS_PER_CORE = 4
"""Most local worker processes per core (each is a Python process with numpy)."""


def _names(values: Sequence[str] | None, option: str) -> list[str] | None:
    # Accept both `--scenarios a b` and `--scenarios a,b`.
    if values is None:
        return None
    names = [
        part.strip() for value in values for part in value.split(",") if part.strip()
    ]
    if not names:
        raise ValueError(f"{option} got no names ({list(values)!r}); give at least one")
    return names


COMMANDS = ("run", "list", "render")
"""The subcommands; with none, ``run`` (``--list`` and ``--render`` are aliases)."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``formation-bench``: ``run``, ``list`` and ``render``.

    Without a subcommand the options of ``run`` apply (``formation-bench`` alone
    runs the standard suite), and ``--list`` and ``--render`` stand for the
    ``list`` and ``render`` subcommands: every command line of the single-command
    ``formation-bench`` means what it meant.
    """
    parser = argparse.ArgumentParser(
        prog="formation-bench",
        description=(
            "Run formation controllers on the same seeded scenarios and report the "
            "env's episode metrics: episodes.jsonl, summary.json, summary.md and "
            "plots in --out. With no arguments: the standard suite (every installed "
            f"controller, every canonical scenario, {STANDARD_EPISODES} episodes each). "
            "The options below are run's; `formation-bench COMMAND --help` lists a "
            "command's own."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("Examples::", 1)[1],
    )
    _subcommands(parser)
    _what_arguments(parser.add_argument_group("what to run (no command, or run)"))
    how = parser.add_argument_group("how to run")
    _how_arguments(how)
    how.add_argument(
        "--list", action="store_true", help="the same as the list command"
    )
    video = parser.add_argument_group("video (--render)")
    video.add_argument(
        "--render", action="store_true", help="the same as the render command"
    )
    _video_arguments(video)
    return parser


def _subcommands(parser: argparse.ArgumentParser) -> None:
    """``run``, ``list``, ``render``: each with only its own options.

    Their options default to "not given" (``SUPPRESS``), so the top-level parser's
    defaults stand and an option given before the subcommand is kept.
    """
    commands = parser.add_subparsers(
        dest="command",
        metavar="{run,list,render}",
        title="commands (default: run)",
    )
    quiet = {"argument_default": argparse.SUPPRESS}
    run = commands.add_parser(
        "run", help="run the benchmark (what formation-bench alone does)", **quiet
    )
    _what_arguments(run.add_argument_group("what to run"))
    _how_arguments(run.add_argument_group("how to run"))
    commands.add_parser("list", help="list controllers and scenarios, then exit")
    render = commands.add_parser(
        "render",
        help="write a video of the first --controllers on the first --scenarios at "
        "--seed instead of benchmarking",
        **quiet,
    )
    _what_arguments(render.add_argument_group("what to show"))
    render.add_argument("--out", help="output folder (default bench-results/)")
    _video_arguments(render.add_argument_group("video"))


def _default(group: argparse._ArgumentGroup, value: object) -> object:
    # A subcommand's option that was not given leaves the top-level default alone.
    return group.argument_default if group.argument_default else value


def _what_arguments(what: argparse._ArgumentGroup) -> None:
    what.add_argument(
        "--controllers",
        nargs="+",
        metavar="NAME",
        help="installed names, module:Class, or LABEL=TARGET (default: all installed)",
    )
    what.add_argument(
        "--scenarios",
        nargs="+",
        metavar="NAME",
        help="scenario names (default: all canonical ones)",
    )
    what.add_argument(
        "--episodes",
        type=int,
        metavar="N",
        help=f"episodes per scenario (default {STANDARD_EPISODES}; "
        f"fixed-start scenarios run 1)",
    )
    what.add_argument(
        "--seed",
        type=int,
        default=_default(what, 0),
        help="base seed: episode e starts from seed + e (default 0)",
    )
    what.add_argument(
        "--param",
        action="append",
        default=_default(what, []),
        metavar="LABEL.KEY=VALUE",
        help="controller parameter override, e.g. vector_field.epsilon=3 (repeatable)",
    )
    what.add_argument(
        "--env",
        action="append",
        default=_default(what, []),
        metavar="KEY=VALUE",
        help="environment keyword argument for every run, e.g. position_noise=0.001",
    )
    what.add_argument(
        "--quick",
        action="store_true",
        help=f"smoke run: scenarios {', '.join(QUICK_SCENARIOS)}, "
        f"{QUICK_EPISODES} episodes",
    )
    what.add_argument(
        "--batch-size",
        type=int,
        metavar="B",
        help=f"episodes stepped together: learned controllers run in fixed groups "
        f"of B (default {STANDARD_BATCH_SIZE}; part of their results' identity); the "
        f"analytic laws refill a finished slot with the next episode, B slots "
        f"(default: by team size, same records whatever B)",
    )


def _how_arguments(how: argparse._ArgumentGroup) -> None:
    how.add_argument(
        "--out",
        default=_default(how, "bench-results"),
        help=f"output folder (default bench-results/); a missing or empty one is "
        f"created and marked as a results folder (a {MARKER} file)",
    )
    how.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help=f"local worker processes (default: the cores, here {default_workers()}); "
        f"even with 1, controllers run in a worker process, so one that crashes "
        f"(segfault, exit) fails its rows and the others go on",
    )
    how.add_argument(
        "--resume",
        action="store_true",
        help=f"keep the episodes already in --out and run only the missing ones; "
        f"each record is checked against the recorded settings and the SHA-256 of "
        f"every model file. Only in a folder formation-bench created (it holds a "
        f"{MARKER} marker), or a results folder of an older formation-bench "
        f"(a run.json of its own and episodes.jsonl, no marker), which is then "
        f"marked",
    )
    how.add_argument(
        "--overwrite",
        action="store_true",
        help=f"replace the results of an earlier run in --out, only in a folder that "
        f"holds the {MARKER} marker (or a results folder of an older "
        f"formation-bench, as for --resume). Removed: {', '.join(RESULT_FILES)}, "
        f"traces/*__*__NNNN.npz, the figures in plots/ and their temporary "
        f"files; every other file stays. A non-empty --out without the marker is "
        f"refused with or without --resume/--overwrite, and nothing in it changes",
    )
    how.add_argument(
        "--backend",
        choices=("local", "ray"),
        default=_default(how, "local"),
        help="local processes, or Ray tasks (pip install 'formation-env[ray]')",
    )
    how.add_argument(
        "--address", help="Ray cluster address (e.g. auto, ray://host:10001)"
    )
    how.add_argument("--no-plots", action="store_true", help="skip the figures")
    how.add_argument("--no-progress", action="store_true", help="no progress bar")


def _video_arguments(video: argparse._ArgumentGroup) -> None:
    video.add_argument(
        "--video",
        metavar="PATH",
        help="video file, .gif or .mp4 "
        "(default OUT/videos/CONTROLLER__SCENARIO__seedS.gif)",
    )
    video.add_argument(
        "--fps", type=int, help=f"video frames per second (default {DEFAULT_FPS})"
    )
    video.add_argument(
        "--speed",
        type=float,
        help=f"simulated seconds per video second (default {DEFAULT_SPEED:g})",
    )


def _list() -> int:
    from formation_env.bench.plan import default_controllers
    from formation_env.policy import EntryPointError, resolve
    from formation_env.scenarios import CANONICAL, SCENARIOS

    print("controllers:")
    for name in default_controllers():
        try:
            resolve(name, load=False)
            note = ""
        except EntryPointError as error:
            note = f"  (not available: {error})"
        print(f"  {name}{note}")
    print("scenarios:")
    for name in CANONICAL:
        s = SCENARIOS[name]
        print(f"  {name:15s} n={s.n_agents:<3d} {s.description}")
    return 0


def _check_options(args: argparse.Namespace) -> None:
    """Refuse flags that contradict each other or would be ignored silently."""
    if not str(args.out).strip():
        raise ValueError("--out is empty; give a folder, e.g. --out bench-results")
    if args.resume and args.overwrite:
        raise ValueError(
            "--resume keeps the results in --out and --overwrite replaces them; "
            "pass one of them"
        )
    if args.address is not None and args.backend != "ray":
        raise ValueError(f"--address {args.address} needs --backend ray")
    if not args.render:
        given = [f for f in ("video", "fps", "speed") if getattr(args, f) is not None]
        if given:
            raise ValueError(f"--{given[0]} needs --render")
    if args.fps is not None and args.fps < 1:
        raise ValueError(f"--fps must be >= 1, got {args.fps}")
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise ValueError(f"--speed must be a finite number > 0, got {args.speed}")
    if args.workers is not None:
        from formation_env.bench.config import default_workers

        most = WORKERS_PER_CORE * default_workers()
        if args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        if args.backend == "local" and args.workers > most:
            raise ValueError(
                f"--workers {args.workers} is over {WORKERS_PER_CORE} per core "
                f"({most} here); use fewer, or --backend ray for a cluster"
            )


def _config(args: argparse.Namespace) -> BenchConfig:
    """The run's configuration from the parsed options.

    Raises:
        ValueError: any bad option, naming it and the fix.
    """
    from formation_env.bench.plan import default_controllers
    from formation_env.policy import EntryPointError, resolve

    _check_options(args)
    names = _names(args.controllers, "--controllers") or default_controllers()
    specs = [parse_controller(name) for name in names]
    scenarios = _names(args.scenarios, "--scenarios") or (
        list(QUICK_SCENARIOS) if args.quick else None
    )
    env = {}
    for text in args.env:
        _, key, value = parse_assignment(text, dotted=False)
        env[key] = value
    overrides = [parse_assignment(text, dotted=True) for text in args.param]
    kwargs = {"controllers": tuple(specs), "seed": args.seed, "env": env}
    if scenarios is not None:
        kwargs["scenarios"] = tuple(scenarios)
    if args.episodes is not None:
        kwargs["episodes"] = args.episodes
    elif args.quick:
        kwargs["episodes"] = QUICK_EPISODES
    if args.batch_size is not None:
        kwargs["batch_size"] = kwargs["refill_batch_size"] = args.batch_size
    elif args.quick:
        kwargs["batch_size"] = QUICK_EPISODES
    config = BenchConfig(**kwargs).with_params(overrides)
    for spec in config.controllers:
        try:
            resolve(spec.target, load=False)
        except EntryPointError:
            pass  # reported in its rows; the other controllers still run
    return config


def _warn(text: str) -> None:
    print(f"formation-bench: warning: {text}", file=sys.stderr)


def _error(text: object) -> int:
    print(f"formation-bench: error: {text}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``formation-bench``.

    Returns:
        The exit status: 0 when the run finished with at least one row that ran (a
        controller that raised or crashed its worker process, even with
        ``--workers 1``, is a failed row), 1 when every row failed or was
        unavailable, 2 for bad options or an unusable or refused ``--out`` (nothing
        run, nothing in it changed), 130 when interrupted.
    """
    # Learned controllers load torch lazily; in this process it would otherwise start a
    # thread per core, and their small MLPs run about 3x faster on one (the worker
    # processes already use one). numpy's BLAS pools were set up at import already.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    command = _command(args, parser)
    if command == "list":
        try:
            return _list()
        except BrokenPipeError:
            # `formation-bench --list | head`: the reader left; nothing is wrong.
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
    try:
        config = _config(args)
    except ValueError as error:
        parser.error(str(error))
    if command == "render":
        return _render(args, config)
    line = shlex.join(["formation-bench", *(sys.argv[1:] if argv is None else argv)])
    return _run(args, config, line)


def _command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> str:
    """The subcommand to run: the one named, else ``--list``, ``--render`` or run.

    The flags are the subcommands' old spellings: ``--list`` wins over ``--render``
    as it always did; a flag beside another subcommand is refused (exit 2).
    """
    flags = [name for name in ("list", "render") if getattr(args, name)]
    if args.command is None:
        command = flags[0] if flags else "run"
    elif flags and flags != [args.command]:
        parser.error(
            f"--{flags[0]} with the {args.command} command; give one of them, e.g. "
            f"formation-bench {flags[0]}"
        )
    else:
        command = args.command
    # The render command is --render: its options are checked the same way.
    args.render = command == "render"
    return command


def _run(args: argparse.Namespace, config: BenchConfig, command: str) -> int:
    from formation_env.bench.layout import ResultsLayout
    from formation_env.bench.run import run_benchmark
    from formation_env.bench.storage import FolderLocked

    layout = ResultsLayout(Path(args.out))
    try:
        result = run_benchmark(
            config,
            out=args.out,
            workers=args.workers or default_workers(),
            backend=args.backend,
            address=args.address,
            resume=args.resume,
            overwrite=args.overwrite,
            plots=not args.no_plots,
            progress=not args.no_progress,
            command=command,
            warn=_warn,
        )
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: finished episodes are in {layout.episodes}; run the same "
            f"command with --resume to continue",
            file=sys.stderr,
        )
        return 130
    except (ValueError, ImportError, FolderLocked) as error:
        return _error(error)
    except OSError as error:
        # A failure while writing (a full disk): what was written is kept.
        return _error(
            f"writing the results failed: {error}; the finished episodes are in "
            f"{layout.episodes}: fix the cause and run again with --resume"
        )
    return _report(result)


def _report(result) -> int:
    from formation_env.bench.aggregate import speed_table, terminal_table

    rows = result.summary["rows"]
    print(terminal_table(rows))  # 100 columns; the full table is in summary.md
    for row in rows:
        if row["status"] == "failed":
            _warn(f"{row['controller']} on {row['scenario']} failed: {row['error']}")
    where = f"full table in {result.out / 'summary.md'}"
    if result.plots:
        where += f", plots in {result.out / 'plots'}"
    print("\n" + speed_table(result.records, [row["controller"] for row in rows]))
    total = len(result.records)
    resumed = f" ({result.episodes_run} run now)" if total != result.episodes_run else ""
    print(
        f"\n{total} episodes in the folder{resumed}, {result.wall_s:.1f} s wall; {where}"
    )
    if result.all_failed:
        _error(
            "no controller ran on any scenario (every row failed or is not available)"
        )
        return 1
    return 0


def _render(args: argparse.Namespace, config: BenchConfig) -> int:
    from formation_env.bench.layout import ResultsLayout
    from formation_env.bench.video import render_episode

    spec = config.controllers[0]
    scenario = config.scenarios[0] if args.scenarios or args.quick else "paper_exp2"
    layout = ResultsLayout(Path(args.out))
    path = (
        Path(args.video)
        if args.video
        else layout.video(spec.label, scenario, args.seed)
    )
    try:
        if not args.video and layout.kind() in ("missing", "empty"):
            # Ours, so that a benchmark run into it later finds a results folder.
            from formation_env.bench.storage import mark_folder

            mark_folder(layout)
        record = render_episode(
            spec.target,
            scenario,
            args.seed,
            path,
            spec.params,
            config.env,
            fps=args.fps or DEFAULT_FPS,
            speed=args.speed or DEFAULT_SPEED,
        )
    except (ValueError, ImportError) as error:
        return _error(error)
    except OSError as error:
        return _error(f"cannot write the video {path}: {error}")
    print(
        f"{record['path']}: {spec.label} on {scenario}, seed {args.seed}, "
        f"{record['frames']} frames; success={record['success']}, "
        f"collision={record['collision']}, "
        f"min distance ratio={record['min_distance_ratio']:.3f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
