"""The episode records do not depend on how a suite was run.

The same small suite goes through three code paths: ``formation-bench`` with the old
flags on one worker, the ``run`` command on two workers, and ``run_benchmark`` from
Python interrupted after a few episodes and then resumed. Their ``episodes.jsonl``
must hold the same records, every field but the timing ``wall_s``: the check that a
change of the pipeline changed no episode.
"""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import pytest

from formation_env.bench import BenchConfig, ControllerSpec, run_benchmark
from formation_env.bench.cli import main

pytestmark = pytest.mark.slow

TIMING = {"wall_s"}


def _controllers() -> list[str]:
    installed = metadata.entry_points(group="formation_env.controllers").names
    own = ["p=bench_helpers:Proportional", "r=bench_helpers:Repulsive"]
    return own + [n for n in ("vector_field", "cbf") if n in installed]


def _records(out: Path) -> list[dict]:
    lines = (out / "episodes.jsonl").read_text(encoding="utf-8").splitlines()
    records = [json.loads(line) for line in lines]
    return sorted(
        ({k: v for k, v in r.items() if k not in TIMING} for r in records),
        key=lambda r: (r["controller"], r["scenario"], r["episode"]),
    )


def _argv(out: Path, workers: int) -> list[str]:
    return [
        "--controllers", *_controllers(),
        "--scenarios", "pair", "triangle", "corridor",
        "--episodes", "5", "--batch-size", "2", "--env", "max_cycles=400",
        "--workers", str(workers), "--out", str(out), "--no-plots", "--no-progress",
    ]  # fmt: skip


class _Stop(KeyboardInterrupt):
    """Raised from ``on_episode``: an interrupt after a few episodes."""


def _interrupted_then_resumed(out: Path) -> None:
    specs = tuple(
        ControllerSpec(*name.split("=")) if "=" in name else ControllerSpec(name, name)
        for name in _controllers()
    )
    config = BenchConfig(
        controllers=specs,
        scenarios=("pair", "triangle", "corridor"),
        episodes=5,
        batch_size=2,
        env={"max_cycles": 400},
    )
    seen = []

    def stop_after_three(record: dict) -> None:
        seen.append(record)
        if len(seen) == 3:
            raise _Stop

    with pytest.raises(KeyboardInterrupt):
        run_benchmark(
            config, out, workers=1, plots=False, progress=False,
            on_episode=stop_after_three,
        )  # fmt: skip
    assert 3 <= len(_records(out)) < 5 * 3 * len(specs)
    result = run_benchmark(
        config, out, workers=1, plots=False, progress=False, resume=True
    )
    assert not result.all_failed


def test_three_ways_of_running_a_suite_write_the_same_records(tmp_path):
    flags, command, python = tmp_path / "flags", tmp_path / "command", tmp_path / "py"
    assert main(_argv(flags, workers=1)) == 0
    assert main(["run", *_argv(command, workers=2)]) == 0
    _interrupted_then_resumed(python)
    expected = _records(flags)
    assert len(expected) == 5 * 3 * len(_controllers())
    assert all(r["config_id"] for r in expected)
    assert _records(command) == expected
    assert _records(python) == expected
