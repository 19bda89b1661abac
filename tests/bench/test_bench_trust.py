"""formation-bench owns only what it made; resume compares everything; crashes stay put.

Issue "Trust", items 2, 3, 6, 8 and two parts of 14 (a long label, a torn trace). Each
test fails on the code before the fix.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_env.bench import (
    BenchConfig,
    ControllerSpec,
    ResultsLayout,
    read_episodes,
    run_benchmark,
    without_timing,
)
from formation_env.bench.cli import main
from formation_env.bench.layout import LOCK, MARKER, TRACE_KEYS
from formation_env.bench.runner import _trace_arrays

TESTS = Path(__file__).resolve().parent
P = ControllerSpec("p", "bench_helpers:Proportional")
SHORT = {"max_cycles": 100}


def config(**overrides) -> BenchConfig:
    kwargs = dict(
        controllers=(P,), scenarios=("pair",), episodes=2, batch_size=2, env=SHORT
    )
    kwargs.update(overrides)
    return BenchConfig(**kwargs)


def run(cfg, out, **kwargs):
    kwargs.setdefault("plots", False)
    kwargs.setdefault("progress", False)
    return run_benchmark(cfg, out=out, **kwargs)


def snapshot(root: Path) -> dict[str, str]:
    """SHA-256 of every file under ``root`` (relative path -> hex)."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def cli(out: Path, *extra: str) -> list[str]:
    return ["--controllers", "p=bench_helpers:Proportional", "--scenarios", "pair", "--episodes", "2", "--batch-size", "2", "--env", "max_cycles=100", "--no-plots", "--no-progress", "--out", str(out), *extra]  # fmt: skip


def user_project(root: Path) -> None:
    """A folder that never held a run: files named like the benchmark's own."""
    (root / "plots").mkdir(parents=True)
    (root / "traces").mkdir()
    (root / "config.json").write_text('{"mine": true}')
    (root / "summary.md").write_text("# my notes")
    (root / "plots" / "rates.png").write_bytes(b"my figure")
    (root / "traces" / "a__b__0000.npz").write_bytes(b"my data")
    (root / "traces" / "y.part").write_bytes(b"download")
    (root / ".x.tmp").write_bytes(b"editor swap")
    (root / ".summary.json.1.ab.tmp").write_bytes(b"looks like ours, is not")


# ------------------------------------------------------------- the folder (2)
@pytest.mark.parametrize("flag", [[], ["--resume"], ["--overwrite"]])
def test_a_folder_that_never_held_a_run_is_refused_and_left_alone(
    tmp_path, capsys, flag
):
    user_project(tmp_path)
    before = snapshot(tmp_path)
    entries = sorted(p.name for p in tmp_path.iterdir())
    assert main(cli(tmp_path, *flag)) == 2
    err = capsys.readouterr().err
    assert str(tmp_path) in err and "choose an empty or new --out" in err
    assert "Traceback" not in err
    assert snapshot(tmp_path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == entries  # no lock, no marker


def test_overwrite_removes_only_the_files_of_the_layout(tmp_path):
    out = tmp_path / "res"
    run(config(trace_episodes=1), out, plots=True)
    assert (out / MARKER).is_file()
    mine = {
        out / "notes.txt": b"mine",
        out / "plots" / "my_figure.png": b"mine",
        out / "traces" / "downloaded.npz": b"mine",
        out / "traces" / "y.part": b"mine",
        out / ".notes.txt.1.ab.tmp": b"mine",
    }
    for path, data in mine.items():
        path.write_bytes(data)
    ours = ResultsLayout(out).result_files()
    assert out / "episodes.jsonl" in ours and any(p.suffix == ".npz" for p in ours)
    assert main(cli(out, "--overwrite")) == 0
    assert all(path.read_bytes() == data for path, data in mine.items())


def test_a_results_folder_of_an_older_formation_bench_is_adopted_on_resume(
    tmp_path, capsys
):
    out = tmp_path / "old"
    first = run(config(), out)
    (out / MARKER).unlink()  # as written before folders were marked
    (out / LOCK).unlink()
    before = snapshot(out)
    assert main(cli(out)) == 2
    assert "older formation-bench" in capsys.readouterr().err
    assert snapshot(out) == before and not (out / MARKER).exists()
    again = run(config(), out, resume=True)
    assert again.episodes_run == 0 and (out / MARKER).is_file()
    assert without_timing(again.summary) == without_timing(first.summary)
    # --overwrite adopts one too; a run.json of someone else is no such folder.
    (out / MARKER).unlink()
    (out / "notes.txt").write_text("mine")
    assert main(cli(out, "--overwrite")) == 0
    assert (out / MARKER).is_file() and (out / "notes.txt").read_text() == "mine"
    (out / MARKER).unlink()
    (out / "run.json").write_text('{"name": "my project"}')
    assert main(cli(out, "--resume")) == 2
    assert "no .formation-bench marker" in capsys.readouterr().err


@pytest.mark.parametrize("text", [b"", b"{", b'{"formation_bench": "results", "layout": 99}', b"[]"])  # fmt: skip
def test_a_bad_marker_is_refused(tmp_path, text):
    out = tmp_path / "res"
    run(config(), out)
    (out / MARKER).write_bytes(text)
    before = snapshot(out)
    with pytest.raises(ValueError, match="marker"):
        run(config(), out, resume=True)
    assert snapshot(out) == before


def test_a_refused_run_creates_nothing(tmp_path, capsys):
    out = tmp_path / "new"
    assert main(cli(out, "--env", "frameskip=3")) == 2
    assert not out.exists()


def test_a_folder_with_only_a_render_takes_a_run(tmp_path):
    pytest.importorskip("pygame")
    pytest.importorskip("PIL")
    out = tmp_path / "res"
    argv = ["--render", "--controllers", "p=bench_helpers:Proportional", "--scenarios", "pair", "--env", "max_cycles=40", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    (video,) = (out / "videos").iterdir()
    assert (out / MARKER).is_file()
    assert main(cli(out)) == 0 and video.is_file()


# ------------------------------------------------------------- model files (3)
def _model_run(tmp_path: Path, weights: bytes) -> BenchConfig:
    model = tmp_path / "model.zip"
    model.write_bytes(weights)
    (tmp_path / "model.json").write_text('{"algo": "ppo"}')
    spec = ControllerSpec("m", "bench_helpers:WithModel", {"model": str(model)})
    return config(controllers=(P, spec), episodes=4)


def test_resume_refuses_another_model_file_under_the_same_path(tmp_path):
    out = tmp_path / "res"
    cfg = _model_run(tmp_path, b"weights one")
    run(cfg, out)
    info = json.loads((out / "run.json").read_text())
    assert {Path(m["path"]).name for m in info["provenance"]["models"]} == {
        "model.zip",
        "model.json",
    }
    (tmp_path / "model.zip").write_bytes(b"weights two")
    before = snapshot(out)
    with pytest.raises(ValueError, match=r"model file .*model\.zip.*--overwrite"):
        run(config(controllers=cfg.controllers, episodes=6), out, resume=True)
    assert snapshot(out) == before
    # Without config.json, each record's config_id (model hashes included) refuses.
    (out / "config.json").unlink()
    with pytest.raises(ValueError, match="config_id"):
        run(config(controllers=cfg.controllers, episodes=6), out, resume=True)
    # The metadata beside the model counts too.
    (tmp_path / "model.zip").write_bytes(b"weights one")
    (tmp_path / "model.json").write_text('{"algo": "ppo", "changed": 1}')
    with pytest.raises(ValueError, match="config_id"):
        run(config(controllers=cfg.controllers, episodes=6), out, resume=True)


def test_resume_with_the_same_model_file_goes_on(tmp_path):
    out = tmp_path / "res"
    cfg = _model_run(tmp_path, b"weights")
    run(config(controllers=cfg.controllers, episodes=2), out)
    assert run(cfg, out, resume=True).episodes_run == 2 * 2


# ------------------------------------------------------------- crashes (6)
def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(TESTS), env.get("PYTHONPATH")]))  # fmt: skip
    return env


def test_a_segfault_with_one_worker_fails_its_row_only(tmp_path):
    out = tmp_path / "res"
    argv = [sys.executable, "-m", "formation_env.bench", "--controllers", "p=bench_helpers:Proportional", "s=bench_helpers:Segfaulting", "--scenarios", "pair", "--episodes", "2", "--batch-size", "2", "--env", "max_cycles=100", "--workers", "1", "--no-plots", "--no-progress", "--out", str(out)]  # fmt: skip
    done = subprocess.run(argv, env=_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    rows = {r["controller"]: r for r in json.loads((out / "summary.json").read_text())["rows"]}  # fmt: skip
    assert rows["p"]["status"] == "ok" and rows["p"]["episodes"] == 2
    assert rows["s"]["status"] == "failed"
    assert "SIGSEGV" in rows["s"]["error"]
    # --resume runs the crashing row again, and again only it fails.
    again = subprocess.run([*argv, "--resume"], env=_env(), capture_output=True, text=True, timeout=600)  # fmt: skip
    assert again.returncode == 0, again.stderr


def test_system_exit_in_a_controller_fails_its_row_only(tmp_path):
    exiting = ControllerSpec("x", "bench_helpers:Exiting")
    result = run(config(controllers=(P, exiting)), tmp_path / "res", workers=1)
    rows = {r["controller"]: r for r in result.summary["rows"]}
    assert rows["p"]["status"] == "ok" and rows["p"]["episodes"] == 2
    assert rows["x"]["status"] == "failed" and "SystemExit: 3" in rows["x"]["error"]


# ------------------------------------------------------------- episodes.jsonl (8)
BAD_LINES = [
    b"[" * 100_000 + b"]" * 100_000,
    b'{"controller": "p", "scenario": "pair", "episode": 0, "x": '
    + b"[" * 50_000
    + b"]" * 50_000
    + b"}",  # fmt: skip
    b'{"controller": "p", "scenario": "pair", "episode": 1' + b"0" * 5000 + b"}",
    b'{"controller": "p", "scenario": "pair", "episode": 0, "seed": 0, "success": "yes"}',  # fmt: skip
    b'{"controller": "p", "scenario": "pair", "episode": 0, "seed": 0, "final_error_m": 1e999}',  # fmt: skip
    b'{"controller": "p", "scenario": "pair", "episode": 0, "seed": 0, "wall_s": {"a": 1}}',  # fmt: skip
    b'{"controller": "p", "scenario": "pair", "episode": 0, "seed": 0, "length": NaN}',
]


@pytest.mark.parametrize("bad", BAD_LINES, ids=range(len(BAD_LINES)))
def test_any_malformed_line_is_cut_never_a_traceback(tmp_path, bad):
    out = tmp_path / "res"
    full = run(config(), out)
    assert full.episodes_run == 2, full.summary["rows"]
    text = (out / "episodes.jsonl").read_bytes().splitlines(keepends=True)
    text[0] = bad + b"\n"
    (out / "episodes.jsonl").write_bytes(b"".join(text))
    warnings: list[str] = []
    resumed = run(config(), out, resume=True, warn=warnings.append)
    assert resumed.episodes_run == 1 and "line 1" in warnings[0]
    assert (out / "episodes.rejected.jsonl").read_bytes() == bad + b"\n"
    assert without_timing(resumed.summary) == without_timing(full.summary)


def test_a_deeply_nested_config_json_is_a_clear_error(tmp_path, capsys):
    out = tmp_path / "res"
    run(config(), out)
    (out / "config.json").write_bytes(b"[" * 100_000 + b"]" * 100_000)
    assert main(cli(out, "--resume")) == 2
    err = capsys.readouterr().err
    assert "config.json is unreadable" in err and "Traceback" not in err


# ------------------------------------------------------------- labels, traces (14)
def test_a_long_label_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "res"
    label = "x" * 300
    with pytest.raises(ValueError, match="too long"):
        config(controllers=(ControllerSpec(label, "bench_helpers:Proportional"),))
    argv = cli(out)
    argv[1] = f"{label}=bench_helpers:Proportional"
    with pytest.raises(SystemExit) as refused:  # argparse: a bad option
        main(argv)
    assert refused.value.code == 2
    assert "too long" in capsys.readouterr().err and not out.exists()
    # 41 three-byte letters are 123 bytes of a file name: too long as well.
    with pytest.raises(ValueError, match="too long"):
        config(controllers=(ControllerSpec("\u6f22" * 41, P.target),))
    ok = "é" * 60  # 120 bytes: fits
    result = run(config(controllers=(ControllerSpec(ok, P.target),)), out)
    assert result.summary["rows"][0]["status"] == "ok"


def readable(path: Path) -> bool:
    """Whether a trace file reads back whole, every array of the layout."""
    try:
        with np.load(path) as data:
            return all(np.asarray(data[key]).size >= 0 for key in TRACE_KEYS)
    except Exception:  # noqa: BLE001 - any failure to read
        return False


def test_a_torn_trace_is_simulated_again_on_resume(tmp_path):
    out = tmp_path / "res"
    run(config(trace_episodes=2), out)
    layout = ResultsLayout(out)
    torn, damaged = layout.trace("p", "pair", 0), layout.trace("p", "pair", 1)
    good = torn.read_bytes()
    with np.load(torn) as data:
        expected = {key: data[key] for key in TRACE_KEYS}
    torn.write_bytes(good[: len(good) // 2])
    data = bytearray(damaged.read_bytes())
    data[len(data) // 3] ^= 0xFF  # a flipped byte inside an array
    damaged.write_bytes(bytes(data))
    assert not readable(torn) and not readable(damaged)
    assert not layout.trace_complete(torn) and not layout.trace_complete(damaged)
    assert run(config(trace_episodes=2), out, resume=True).episodes_run == 0
    assert readable(torn) and readable(damaged)
    with np.load(torn) as data:  # the same episode, simulated again
        assert all(np.array_equal(data[k], v) for k, v in expected.items())


def test_trace_files_hold_the_arrays_the_layout_names():
    class Task:
        class formation:
            offsets = np.zeros((2, 2))

        d = 0.2

    arrays = {k: np.zeros(3) for k in ("time_s", "poses", "front_points", "min_distance", "formation_error")}  # fmt: skip
    assert set(_trace_arrays(arrays, Task)) == set(TRACE_KEYS)


# ------------------------------------------------------------- property (2)
NAMES = st.sampled_from(
    ["config.json", "summary.md", "summary.json", "run.json", "episodes.jsonl",
     "errors.jsonl", "episodes.rejected.jsonl", ".x.tmp", ".summary.json.1.ab.tmp",
     "plots/a.png", "plots/rates.png", "plots/trajectories/pair.png",
     "traces/y.part", "traces/p__pair__0000.npz", "traces/.p__pair__0000.npz.7.ff.tmp",
     "videos/v.gif", "notes.txt", "sub/deep/file"]
)  # fmt: skip
CONTENT = st.one_of(
    st.binary(max_size=64),
    st.sampled_from([b"{}", b'{"rows": []}', b"[" * 5000, b'{"status": "running"}']),
)


@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    files=st.dictionaries(NAMES, CONTENT, max_size=6),
    flag=st.sampled_from([[], ["--resume"], ["--overwrite"]]),
)
def test_nothing_foreign_changes_whatever_the_folder_holds(files, flag):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        out.mkdir()
        for name, data in files.items():
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            (out / name).write_bytes(data)
        before = snapshot(out)
        argv = ["--controllers", "vector_field", "--scenarios", "pair", "--episodes", "1", "--env", "max_cycles=40", "--no-plots", "--no-progress", "--out", str(out), *flag]  # fmt: skip
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            status = main(argv)
        after = snapshot(out)
    assert {k: after.get(k) for k in before} == before, err.getvalue()
    if before:
        assert status == 2 and "choose an empty or new --out" in err.getvalue()
        assert set(after) == set(before)
    else:
        assert status == 0 and MARKER in after, err.getvalue()
    assert "Traceback" not in err.getvalue()


def test_the_records_of_a_run_read_back(tmp_path):
    # The stricter reading of records keeps every record a run writes.
    result = run(config(episodes=3, batch_size=3), tmp_path / "res")
    records = read_episodes(tmp_path / "res" / "episodes.jsonl")
    assert len(records) == result.episodes_run == 3
