"""formation-train under faults: bad flags, interrupts, torn files, kill -9, resume."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import torch  # noqa: E402

from agents import runstate  # noqa: E402
from agents.train import TrainConfig, main, make_config, train  # noqa: E402
from agents.vec_env import FormationVecEnv  # noqa: E402

torch.set_num_threads(1)

# Rollout: n_steps * num_teams * n = 16 * 4 * 2 = 128 robot-steps.
TINY = dict(
    total_timesteps=1024,
    num_teams=4,
    n_steps=16,
    batch_size=64,
    n_epochs=1,
    eval_every=256,
    eval_episodes=2,
    final_episodes=1,
    checkpoint_every=256,
    progress_bar=False,
    tensorboard=False,
    env_kwargs={"max_cycles": 30},
)


def tiny(tmp_path, **overrides) -> TrainConfig:
    kwargs = dict(TINY, out=str(tmp_path), **overrides)
    return make_config("pair", "ppo", **kwargs)


def history(run: Path) -> list[dict]:
    """Evaluation rows without the wall-clock field (the only one that may differ)."""
    rows = runstate.read_jsonl(run / "evaluations.jsonl")
    return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in rows]


def cli_args(out: Path, **extra) -> list[str]:
    args = ["--scenario", "pair", "--out", str(out)]
    for key, value in (TINY | extra).items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            args.append(flag if value else "--no-" + key.replace("_", "-"))
        elif isinstance(value, dict):
            args += [flag, json.dumps(value)]
        else:
            args += [flag, str(value)]
    return args


# ------------------------------------------------------------------------ bad flags
@pytest.mark.parametrize(
    "overrides, match",
    [
        (dict(eval_every=-1), "eval-every must be an integer >= 0"),
        (dict(checkpoint_every=0), "checkpoint-every must be an integer >= 1"),
        (dict(checkpoint_every=-5), "checkpoint-every must be an integer >= 1"),
        (dict(eval_episodes=0), "eval-episodes must be an integer >= 1"),
        (dict(final_episodes=0), "final-episodes must be an integer >= 1"),
        (dict(eval_every=1.5), "eval-every must be an integer"),
    ],
)
def test_bad_intervals_are_refused(tmp_path, overrides, match):
    with pytest.raises(ValueError, match=match):
        tiny(tmp_path, **overrides)


def test_cli_refuses_bad_intervals_with_a_message(tmp_path, capsys):
    for flag, value in (("--eval-every", "-1"), ("--checkpoint-every", "0")):
        assert main(["--scenario", "pair", flag, value, "--out", str(tmp_path)]) == 2
        assert f"{flag[2:]} must be an integer" in capsys.readouterr().err
    # --eval-episodes 0 used to crash with a KeyError.
    assert main(["--eval-episodes", "0", "--out", str(tmp_path)]) == 2
    assert "eval-episodes must be an integer >= 1" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_help_marks_the_options_the_presets_set(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    # The presets differ on the budget and the step size: the table is in the docs.
    assert (
        "--total-timesteps N Training budget [robot-steps] (0: the DAgger fit only) "
        "[per preset]" in text
    )
    assert "--learning-rate X Adam step size [per preset]" in text
    assert "--gamma X Discount per env step [0.99]" in text
    assert "docs/training.md" in text and "mix residual_ppo:" not in text


def test_total_timesteps_is_rounded_to_whole_rollouts_with_a_note(tmp_path, capsys):
    result = train(tiny(tmp_path, total_timesteps=300, eval_every=0))
    assert "--total-timesteps 300 rounded up to 384" in capsys.readouterr().err
    assert result.model.num_timesteps == 384
    config = json.loads((tmp_path / "pair__ppo__0" / "config.json").read_text())
    assert config["total_timesteps"] == 384


# ------------------------------------------------------------------------- resume
@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean")
    result = train(tiny(out))
    return out / "pair__ppo__0", result


def test_evaluations_at_the_expected_steps(uninterrupted):
    run, _ = uninterrupted
    assert [row["timesteps"] for row in history(run)] == [256, 512, 768, 1024]


@pytest.mark.parametrize("seed", [0, 1])
def test_interrupt_then_resume_equals_an_uninterrupted_run(
    tmp_path, monkeypatch, uninterrupted, seed
):
    run_clean, clean = uninterrupted
    stop = random.Random(seed).randint(5, 60)  # env steps of 8 slots: 40-480 steps
    calls = {"n": 0}
    original = FormationVecEnv.step_wait

    def flaky(self):
        calls["n"] += 1
        if calls["n"] == stop:
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(FormationVecEnv, "step_wait", flaky)
    with pytest.raises(KeyboardInterrupt):
        train(tiny(tmp_path))
    monkeypatch.setattr(FormationVecEnv, "step_wait", original)
    resumed = train(tiny(tmp_path, resume=True))
    run = tmp_path / "pair__ppo__0"
    assert history(run) == history(run_clean)
    for key, value in clean.model.policy.state_dict().items():
        assert torch.equal(resumed.model.policy.state_dict()[key], value), key


def test_resume_skips_a_torn_checkpoint_and_a_torn_log(
    tmp_path, uninterrupted, recwarn
):
    run_clean, _ = uninterrupted
    train(tiny(tmp_path))
    run = tmp_path / "pair__ppo__0"
    ckpts = run / "checkpoints"
    # A kill during the newest checkpoint's write: its zip is cut short.
    newest = ckpts / "ckpt_1024.zip"
    newest.write_bytes(newest.read_bytes()[:100])
    # ... and the next newest lost its json (killed before the commit marker).
    (ckpts / "ckpt_768.json").unlink()
    # A corrupt middle line and a partial last line in the evaluation log.
    lines = (run / "evaluations.jsonl").read_text().splitlines()
    lines.insert(1, '{"timesteps": 99, "succ')
    (run / "evaluations.jsonl").write_text("\n".join(lines) + '\n{"timest')
    with pytest.warns(RuntimeWarning) as caught:
        train(tiny(tmp_path, resume=True))
    text = " ".join(str(w.message) for w in caught)
    assert "ckpt_1024: ckpt_1024.zip does not match its hash" in text
    assert "ckpt_768: unreadable ckpt_768.json" in text
    assert "resuming from" not in text  # (printed, not warned)
    assert "skipped 2 unreadable evaluation line(s)" in text
    assert history(run) == history(run_clean)


def test_resume_refuses_other_settings(tmp_path):
    train(tiny(tmp_path, total_timesteps=256))
    with pytest.raises(ValueError, match="learning_rate: 0.001 -> 0.5"):
        train(tiny(tmp_path, resume=True, learning_rate=0.5))
    with pytest.raises(FileNotFoundError, match="no run in"):
        train(tiny(tmp_path, resume=True, run_name="typo"))


def test_resume_of_a_run_killed_before_its_first_file_starts_over(tmp_path):
    (tmp_path / "pair__ppo__0").mkdir()  # kill -9 right after the folder was made
    train(tiny(tmp_path, resume=True, total_timesteps=256))
    assert (tmp_path / "pair__ppo__0" / "model.json").is_file()


def test_resume_without_a_complete_checkpoint_starts_over(tmp_path, uninterrupted):
    run_clean, _ = uninterrupted
    run = tmp_path / "pair__ppo__0"
    run.mkdir()
    (run / "config.json").write_text("{")  # killed before anything else was written
    with pytest.warns(RuntimeWarning, match="no complete checkpoint"):
        train(tiny(tmp_path, resume=True))
    assert history(run) == history(run_clean)


# ------------------------------------------------------------------ atomic writes
def test_atomic_write_leaves_the_old_file_when_interrupted(tmp_path, monkeypatch):
    target = tmp_path / "state.json"
    runstate.atomic_write(target, "old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(runstate.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        runstate.atomic_write(target, "new")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]


def test_read_jsonl_keeps_valid_records_around_bad_ones(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_bytes(b'{"a": 1}\n[1, 2]\n\xff\xfe{bad\n{"a": 2}\n{"a": 3')
    with pytest.warns(RuntimeWarning, match="skipped 3 unreadable"):
        assert runstate.read_jsonl(path) == [{"a": 1}, {"a": 2}]


# ------------------------------------------------------------------- kill -9 test
def _run_cli(out: Path, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1")
    code = "import sys; from agents.train import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.Popen(
        [sys.executable, "-c", code, *cli_args(out, total_timesteps=2048), *extra],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        cwd=Path(__file__).resolve().parents[2],
    )


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL is POSIX")
def test_kill_9_at_a_random_point_then_resume_equals_an_uninterrupted_run(tmp_path):
    clean_out, killed_out = tmp_path / "clean", tmp_path / "killed"
    start = time.perf_counter()
    proc = _run_cli(clean_out)
    assert proc.wait(timeout=300) == 0, proc.stderr.read().decode()
    duration = time.perf_counter() - start
    rng = random.Random()
    for attempt in range(3):
        proc = _run_cli(killed_out, *(["--resume"] if attempt else []))
        # Somewhere between start-up and the end of the run: mid-rollout, mid-update,
        # mid-evaluation or mid-checkpoint-write.
        time.sleep(rng.uniform(0.3, 0.9) * duration)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    # Kill -9 may land before the first file: then start plainly, else resume.
    started = (killed_out / "pair__ppo__0").is_dir()
    proc = _run_cli(killed_out, *(["--resume"] if started else []))
    assert proc.wait(timeout=300) == 0, proc.stderr.read().decode()
    assert history(killed_out / "pair__ppo__0") == history(clean_out / "pair__ppo__0")
    clean_meta = json.loads((clean_out / "pair__ppo__0" / "model.json").read_text())
    meta = json.loads((killed_out / "pair__ppo__0" / "model.json").read_text())
    assert meta["sha256"] and meta["timesteps"] == clean_meta["timesteps"]
    assert meta["evaluation"] == clean_meta["evaluation"]
