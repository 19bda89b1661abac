"""An adversarial pass over every formation-bench flag (property-based).

Whatever the arguments, the CLI ends with a documented status (0 ran, 1 every row
failed, 2 bad input) and, for 2, one line that names the problem; never a
traceback. The episodes themselves are not stepped here (``_execute`` is a no-op):
what is under test is everything around them, the folder included.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_env.bench import run
from formation_env.bench.cli import main

NUMBERS = ["1", "0", "-1", "2", "1e300", "-1e300", "NaN", "Infinity", "1e12", "10000"]
JUNK = ["", " ", "abc", "true", "null", '"0.01"', "[1, 2]", "{}", "=", ",", "é", "\x00"]
VALUES = NUMBERS + JUNK
GOOD_ENV = [
    "max_cycles=10",
    "dt=0.05",
    "position_noise=0.001",
    "d=0.2",
    "spawn_radius=1",
]
ENV_KEYS = ["max_cycles", "dt", "d", "position_noise", "n_agents", "frameskip", "scenario", "", "spawn_radius"]  # fmt: skip
GOOD_CONTROLLERS = ["p=bench_helpers:Proportional", "r=bench_helpers:Repulsive"]
BAD_CONTROLLERS = [
    "x=bench_helpers:broken_factory",
    "",
    ",",
    "=",
    "a=",
    "no_such_controller",
    "bench_helpers:Nope",
    "no_such_module:X",
    "os:path",
    "p=bench_helpers:Proportional,p=bench_helpers:Repulsive",
    "a/b=bench_helpers:Proportional",
]
SCENARIOS = ["pair", "triangle", "pair", "triangle", "", ",", "trianglee", "pair,pair"]


def _mostly(good: list, bad: list) -> st.SearchStrategy:
    # Valid values three times as often: most examples must get past the parser to
    # reach the folder, the resume checks and the env's own validation.
    return st.one_of(st.sampled_from(good), st.sampled_from(good), st.sampled_from(good), st.sampled_from(bad))  # fmt: skip


INTS = st.one_of(
    _mostly(["1", "2", "3"], ["0", "-1", "1.5", "", "x", "1e3", "0x10"]),
    st.integers(-(2**70), 2**70).map(str),
)


def _flag(name: str, values) -> st.SearchStrategy[list[str]]:
    return values.map(lambda v: [name, *(v if isinstance(v, list) else [v])])


ENV = st.one_of(
    st.sampled_from(GOOD_ENV),
    st.tuples(st.sampled_from(ENV_KEYS), st.sampled_from(VALUES)).map("=".join),
)
PARAM = st.tuples(
    _mostly(["p.gain"], ["q.gain", "gain", "p.", ".x", "p.nope"]),
    _mostly(["1", "2.5"], VALUES),
).map("=".join)
FLAGS = st.one_of(
    _flag(
        "--controllers",
        st.lists(_mostly(GOOD_CONTROLLERS, BAD_CONTROLLERS), min_size=1, max_size=3),
    ),  # fmt: skip
    _flag("--scenarios", st.lists(st.sampled_from(SCENARIOS), min_size=1, max_size=2)),
    _flag("--episodes", INTS),
    _flag("--seed", INTS),
    _flag("--batch-size", INTS),
    _flag("--workers", INTS),
    _flag("--fps", INTS),
    _flag("--speed", st.sampled_from(VALUES)),
    _flag("--video", st.sampled_from(["v.gif", ""])),
    _flag("--address", st.sampled_from(["auto", ""])),
    _flag("--backend", _mostly(["local"], ["ray", "dask"])),
    _flag("--env", ENV),
    _flag("--param", PARAM),
    st.sampled_from(
        [["--quick"], ["--resume"], ["--overwrite"], ["--no-progress"], ["--list"]]
    ),
)


@pytest.fixture
def no_stepping(monkeypatch):
    monkeypatch.setattr(run, "_execute", lambda *args: None)


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(flags=st.lists(FLAGS, max_size=4), fresh=st.booleans())
def test_any_arguments_end_in_a_documented_status(no_stepping, flags, fresh):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        if not fresh:  # an earlier run's folder
            out.mkdir()
            (out / "summary.json").write_text("{}")
        argv = ["--controllers", "p=bench_helpers:Proportional", "--scenarios", "pair"]
        argv += list(itertools.chain.from_iterable(flags))
        argv += ["--out", str(out), "--no-plots", "--env", "max_cycles=20"]
        err, stdout = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(stdout):
            try:
                status = main(argv)
            except SystemExit as exit_:  # argparse: bad usage
                status = exit_.code
    text = err.getvalue()
    assert status in (0, 1, 2), (argv, status, text)
    assert "Traceback" not in text, (argv, text)
    if status == 2:
        assert "error:" in text, (argv, text)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--speed", "nan", "--render"], "--speed must be a finite number"),
        (["--fps", "0", "--render"], "--fps must be >= 1"),
        (["--fps", "10"], "--fps needs --render"),
        (["--address", "auto"], "--address auto needs --backend ray"),
        (["--scenarios", ","], "--scenarios got no names"),
        (["--controllers", ""], "--controllers got no names"),
        (["--out", ""], "--out is empty"),
        (["--resume", "--overwrite"], "pass one of them"),
        (["--episodes", "10000000"], "episodes must be at most"),
        (["--batch-size", "1000000"], "batch_size must be at most"),
        (["--seed", str(2**63)], "seed must be at most"),
        (["--workers", "100000"], "per core"),
        (["--param", "p.gain=NaN"], "finite numbers"),
        (["--env", "max_cycles=Infinity"], "finite numbers"),
    ],
)
def test_bad_flags_name_the_value_and_the_fix(argv, message, tmp_path, capsys):
    base = ["--controllers", "p=bench_helpers:Proportional", "--scenarios", "pair"]
    if argv[0] in ("--controllers", "--scenarios"):
        base = base[2:] if argv[0] == "--controllers" else base[:2]
    with pytest.raises(SystemExit) as exit_info:
        main([*base, "--out", str(tmp_path / "o"), *argv])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_an_unknown_env_keyword_is_a_clear_error(tmp_path, capsys):
    status = main(["--controllers", "p=bench_helpers:Proportional", "--scenarios", "pair", "--env", "frameskip=3", "--out", str(tmp_path / "o"), "--no-plots"])  # fmt: skip
    err = capsys.readouterr().err
    assert status == 2 and "frameskip" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "config.json").exists()  # refused before writing
