"""``formation-bench``: every controller on the same seeded scenarios, one table.

Examples::

    formation-bench                                   # the standard suite
    formation-bench --quick                           # a smoke run, seconds
    formation-bench --controllers vector_field khatib --scenarios saddle_trap
    formation-bench --controllers vf3=vector_field vector_field --param vf3.epsilon=3
    formation-bench --controllers mypkg.ctl:MyController --scenarios triangle
    formation-bench --resume                          # finish an interrupted run
    formation-bench --backend ray --address auto      # on a Ray cluster
    formation-bench --render --controllers vector_field --scenarios paper_exp2
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from collections.abc import Sequence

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

__all__ = ["main", "build_parser"]


def _names(values: Sequence[str] | None) -> list[str] | None:
    # Accept both `--scenarios a b` and `--scenarios a,b`.
    if values is None:
        return None
    return [part for value in values for part in value.split(",") if part.strip()]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``formation-bench``."""
    parser = argparse.ArgumentParser(
        prog="formation-bench",
        description=(
            "Run formation controllers on the same seeded scenarios and report the "
            "env's episode metrics: episodes.jsonl, summary.json, summary.md and "
            "plots in --out. With no arguments: the standard suite (every installed "
            f"controller, every canonical scenario, {STANDARD_EPISODES} episodes each)."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("Examples::", 1)[1],
    )
    what = parser.add_argument_group("what to run")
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
        default=0,
        help="base seed: episode e starts from seed + e (default 0)",
    )
    what.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="LABEL.KEY=VALUE",
        help="controller parameter override, e.g. vector_field.epsilon=3 (repeatable)",
    )
    what.add_argument(
        "--env",
        action="append",
        default=[],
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
        help=f"episodes stepped together per chunk (default {STANDARD_BATCH_SIZE}; "
        f"part of the results' identity)",
    )
    how = parser.add_argument_group("how to run")
    how.add_argument(
        "--out", default="bench-results", help="output folder (default bench-results/)"
    )
    how.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help=f"local worker processes (default: the cores, here {default_workers()})",
    )
    how.add_argument(
        "--resume",
        action="store_true",
        help="keep the episodes already in --out and run only the missing ones",
    )
    how.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local processes, or Ray tasks (pip install 'formation-env[ray]')",
    )
    how.add_argument(
        "--address", help="Ray cluster address (e.g. auto, ray://host:10001)"
    )
    how.add_argument("--no-plots", action="store_true", help="skip the figures")
    how.add_argument("--no-progress", action="store_true", help="no progress bar")
    how.add_argument(
        "--list", action="store_true", help="list controllers and scenarios, then exit"
    )
    video = parser.add_argument_group("video (--render)")
    video.add_argument(
        "--render",
        action="store_true",
        help="write a video of the first --controllers on the first --scenarios at "
        "--seed instead of benchmarking",
    )
    video.add_argument(
        "--video",
        metavar="PATH",
        help="video file, .gif or .mp4 "
        "(default OUT/videos/CONTROLLER__SCENARIO__seedS.gif)",
    )
    video.add_argument(
        "--fps", type=int, default=25, help="video frames per second (default 25)"
    )
    video.add_argument(
        "--speed",
        type=float,
        default=4.0,
        help="simulated seconds per video second (default 4)",
    )
    return parser


def _list() -> int:
    from formation_env.bench.benchmark import (
        ControllerUnavailable,
        check_target,
        default_controllers,
    )
    from formation_env.scenarios import CANONICAL, SCENARIOS

    print("controllers:")
    for name in default_controllers():
        try:
            check_target(name)
            note = ""
        except ControllerUnavailable as error:
            note = f"  (not available: {error})"
        print(f"  {name}{note}")
    print("scenarios:")
    for name in CANONICAL:
        s = SCENARIOS[name]
        print(f"  {name:15s} n={s.n_agents:<3d} {s.description}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``formation-bench``; returns the exit status."""
    # Learned controllers load torch lazily; in this process it would otherwise start a
    # thread per core, and their small MLPs run about 3x faster on one (the worker
    # processes already use one). numpy's BLAS pools were set up at import already.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list:
        try:
            return _list()
        except BrokenPipeError:
            # `formation-bench --list | head`: the reader left; nothing is wrong.
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
    from formation_env.bench.benchmark import (
        ControllerUnavailable,
        check_target,
        default_controllers,
    )

    try:
        names = _names(args.controllers) or default_controllers()
        specs = [parse_controller(name) for name in names]
        scenarios = _names(args.scenarios) or (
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
            kwargs["batch_size"] = args.batch_size
        elif args.quick:
            kwargs["batch_size"] = QUICK_EPISODES
        config = BenchConfig(**kwargs).with_params(overrides)
        for spec in config.controllers:
            try:
                check_target(spec.target)
            except ControllerUnavailable:
                pass  # reported in its rows; the other controllers still run
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
    except ValueError as error:
        parser.error(str(error))

    if args.render:
        return _render(args, config)

    from formation_env.bench.benchmark import run_benchmark

    workers = args.workers or default_workers()
    command = shlex.join(["formation-bench", *(sys.argv[1:] if argv is None else argv)])
    try:
        result = run_benchmark(
            config,
            out=args.out,
            workers=workers,
            backend=args.backend,
            address=args.address,
            resume=args.resume,
            plots=not args.no_plots,
            progress=not args.no_progress,
            command=command,
        )
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: finished episodes are in {args.out}/episodes.jsonl; run "
            f"the same command with --resume to continue",
            file=sys.stderr,
        )
        return 130
    except (ValueError, ImportError) as error:
        print(f"formation-bench: error: {error}", file=sys.stderr)
        return 2

    from formation_env.bench.aggregate import markdown_table

    table = markdown_table(result.summary["rows"])
    print(table.split("### All metrics", 1)[0].rstrip())
    failed = [r for r in result.summary["rows"] if r["status"] == "failed"]
    for row in failed:
        print(
            f"warning: {row['controller']} on {row['scenario']} failed: {row['error']}",
            file=sys.stderr,
        )
    print(
        f"\n{result.episodes_run} episodes in {result.wall_s:.1f} s; full table in "
        f"{result.out / 'summary.md'}, plots in {result.out / 'plots'}"
    )
    return 0


def _render(args: argparse.Namespace, config: BenchConfig) -> int:
    from pathlib import Path

    from formation_env.bench.video import render_episode

    spec = config.controllers[0]
    scenario = config.scenarios[0] if args.scenarios or args.quick else "paper_exp2"
    path = (
        Path(args.video)
        if args.video
        else (
            Path(args.out)
            / "videos"
            / f"{spec.label.replace(':', '_')}__{scenario}__seed{args.seed}.gif"
        )
    )
    try:
        record = render_episode(
            spec.target,
            scenario,
            args.seed,
            path,
            spec.params,
            config.env,
            fps=args.fps,
            speed=args.speed,
        )
    except (ValueError, ImportError) as error:
        print(f"formation-bench: error: {error}", file=sys.stderr)
        return 2
    print(
        f"{record['path']}: {spec.label} on {scenario}, seed {args.seed}, "
        f"{record['frames']} frames; success={record['success']}, "
        f"collision={record['collision']}, "
        f"min distance ratio={record['min_distance_ratio']:.3f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
