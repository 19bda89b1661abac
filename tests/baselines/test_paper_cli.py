"""The `formation-paper` command."""

import json
import subprocess
import sys

import pytest

from baselines.paper.cli import main


def test_bad_arguments_fail_with_a_message(capsys):
    with pytest.raises(SystemExit) as err:
        main(["--episodes", "0"])
    assert err.value.code == 2
    assert "--episodes must be >= 1" in capsys.readouterr().err


def test_help_runs_as_a_module():
    out = subprocess.run(
        [sys.executable, "-m", "baselines.paper.cli", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--quick" in out.stdout and "--out" in out.stdout


@pytest.mark.slow
def test_quick_run_writes_every_figure_and_table(tmp_path):
    assert main(["--out", str(tmp_path), "--quick", "--episodes", "6"]) == 0
    for name in (
        "fig1_khatib_gradient",
        "fig1_khatib_printed",
        "fig2_vector_field_eps0",
        "fig3_vector_field_eps6",
        "filippov_vs_sampled",
        "epsilon_sweep",
        "fig5_exp1",
        "fig6_exp2",
        "team_triangle",
    ):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000, name
    res = json.loads((tmp_path / "results.json").read_text())
    saddle = [r for r in res["equilibria"] if r["kind"] == "saddle"][0]
    assert saddle["z"] == pytest.approx([2.4, -1.2])
    assert "pseudo-saddle" in (tmp_path / "report.md").read_text()
