"""A run's report and figures written on several processes are the bytes of one."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("rliable")

from formation_env.bench import BenchConfig, ControllerSpec, run_benchmark  # noqa: E402
from formation_env.bench.finish import write_outputs  # noqa: E402
from formation_env.metrics import Metric, register_metric, unregister_metric  # noqa: E402

P = ControllerSpec("p", "bench_helpers:Proportional")
R = ControllerSpec("r", "bench_helpers:Repulsive")
OUTPUTS = ("aggregate.json", "aggregate.md", "marl_eval.json")


def _files(root: Path) -> dict[str, bytes]:
    found = {
        p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*.png")
    }
    return found | {name: (root / name).read_bytes() for name in OUTPUTS}


def _heading_turned(view) -> np.ndarray:
    # Some robot's heading beyond 90 degrees: true in some episodes, not in all.
    return (np.abs(view.poses[..., 2]) > 0.5 * np.pi).any(axis=1)


def test_two_processes_write_the_bytes_of_one_with_a_users_metric(tmp_path):
    # A rate metric registered here only: the pool's spawned processes must get it
    # from the parent, or the rates figure loses its panel and its bytes differ.
    metric = Metric(
        "heading_turned", "a heading beyond 90 degrees", aggregate="rate",
        accumulate="any", step=_heading_turned, kind="bool",
    )  # fmt: skip
    register_metric(metric)
    try:
        config = BenchConfig(
            controllers=(P, R), scenarios=("pair", "triangle"), episodes=4,
            env={"max_cycles": 200},
        )  # fmt: skip
        result = run_benchmark(
            config, out=tmp_path / "run", plots=False, progress=False
        )
        written = {}
        for workers in (1, 2):
            root = tmp_path / f"workers{workers}"
            shutil.copytree(tmp_path / "run", root)
            figures = write_outputs(
                result.summary, result.records, root, True, pytest.fail, workers
            )
            written[workers] = (
                sorted(p.relative_to(root) for p in figures),
                _files(root),
            )
    finally:
        unregister_metric("heading_turned")
    (one, files_one), (two, files_two) = written[1], written[2]
    assert one == two and len(one) >= 5  # rates, min distance, 2 paths, ..., profile
    assert files_one.keys() == files_two.keys()
    assert [k for k in files_one if files_one[k] != files_two[k]] == []


def test_without_matplotlib_the_pool_is_not_started_and_the_report_is_written(
    tmp_path, monkeypatch
):
    import formation_env.bench.plots as plots

    def missing() -> None:
        raise ImportError("plots need matplotlib")

    monkeypatch.setattr(plots, "_matplotlib", missing)
    config = BenchConfig(controllers=(P,), scenarios=("pair",), episodes=2)
    result = run_benchmark(config, out=tmp_path, plots=False, progress=False)
    said: list[str] = []
    figures = write_outputs(
        result.summary, result.records, tmp_path, True, said.append, 2
    )
    assert figures == [] and any("no plots" in s for s in said)
    assert (tmp_path / "marl_eval.json").is_file()


@pytest.mark.parametrize("workers", [0, 1.5, True])
def test_a_bad_worker_count_is_refused_before_anything_is_written(tmp_path, workers):
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        write_outputs({"rows": []}, [], tmp_path, True, pytest.fail, workers)
    assert list(tmp_path.iterdir()) == []
