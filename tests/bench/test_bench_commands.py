"""formation-bench's commands: run, list and render, and the old flags that name them."""

from __future__ import annotations

import json

import pytest

from formation_env.bench import plan, resume, run, writer
from formation_env.bench.cli import build_parser, main
from formation_env.policy import EntryPointError, resolve

SMALL = ["--controllers", "p=bench_helpers:Proportional", "--scenarios", "pair"]
SMALL += ["--episodes", "2", "--batch-size", "2", "--env", "max_cycles=20"]
SMALL += ["--no-plots", "--no-progress", "--workers", "1"]


def test_help_shows_the_commands(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "{run,list,render}" in text
    for command in ("run ", "list ", "render "):
        assert f"    {command}" in text


def test_list_is_the_list_flag(capsys):
    assert main(["--list"]) == 0
    flag = capsys.readouterr().out
    assert main(["list"]) == 0
    assert capsys.readouterr().out == flag
    assert "controllers:" in flag and "scenarios:" in flag


def test_run_takes_only_the_options_of_a_run(capsys):
    for option in (["--fps", "10"], ["--list"], ["--render"]):
        with pytest.raises(SystemExit) as exit_:
            main(["run", *option])
        assert exit_.value.code == 2
        assert "unrecognized arguments" in capsys.readouterr().err


def test_a_flag_beside_another_command_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--render", "list"])
    assert exit_.value.code == 2
    assert "--render with the list command" in capsys.readouterr().err


def test_render_checks_its_options_as_the_flag_did(capsys):
    for argv, message in [
        (["render", "--fps", "0"], "--fps must be >= 1"),
        (["--render", "--fps", "0"], "--fps must be >= 1"),
        (["render", "--speed", "nan"], "--speed must be a finite number"),
    ]:
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 2
        assert message in capsys.readouterr().err


def test_options_before_the_command_are_kept():
    args = build_parser().parse_args(["--seed", "7", "run", "--quick"])
    assert (args.command, args.seed, args.quick, args.out) == ("run", 7, True, "bench-results")
    args = build_parser().parse_args(["run", "--seed", "3"])
    assert (args.seed, args.env, args.backend) == (3, [], "local")


def test_the_run_command_and_no_command_write_the_same_records(tmp_path, monkeypatch):
    stepped = []
    real = run._execute
    monkeypatch.setattr(run, "_execute", lambda *a: (stepped.append(1), real(*a)))
    a, b = tmp_path / "a", tmp_path / "b"
    assert main([*SMALL, "--out", str(a)]) == 0
    assert main(["run", *SMALL, "--out", str(b)]) == 0
    assert len(stepped) == 2

    def records(out):
        lines = (out / "episodes.jsonl").read_text().splitlines()
        return sorted(
            ({k: v for k, v in json.loads(x).items() if k != "wall_s"} for x in lines),
            key=lambda r: (r["controller"], r["scenario"], r["episode"]),
        )

    assert records(a) == records(b) and len(records(a)) == 2


def test_a_controller_is_checked_by_the_one_resolver():
    assert resolve("bench_helpers:Proportional", load=False) is None
    with pytest.raises(ValueError, match="unknown controller 'no_such_thing'"):
        resolve("no_such_thing", load=False)
    from importlib import metadata

    ghost = metadata.EntryPoint("ghost", "no_such_package:g", "formation_env.controllers")
    with pytest.raises(EntryPointError, match="no_such_package"):
        resolve("ghost", load=False, controllers={"ghost": ghost})


def test_the_run_is_split_without_an_import_circle():
    # plan, resume, writer and run import each other in this one direction only.
    import ast
    import inspect

    def imports(module) -> set[str]:
        tree = ast.parse(inspect.getsource(module))
        return {
            node.module.rsplit(".", 1)[-1]
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module
            if node.module.startswith("formation_env.bench.")
        }

    assert not imports(plan) & {"resume", "writer", "run"}
    assert not imports(writer) & {"plan", "resume", "run"}
    assert not imports(resume) & {"writer", "run"}
    assert {"plan", "resume", "writer"} <= imports(run)
