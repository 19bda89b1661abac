"""The documentation site builds with mkdocs --strict (CI installs the docs extra)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    pytest.importorskip("material")
    site = tmp_path / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-6000:]
    for page in ("environment", "extending", "speed", "paper", "results"):
        assert (site / page / "index.html").is_file(), page
    # The results and paper pages show their figures, and the site carries the files.
    for page in ("paper", "results"):
        html = (site / page / "index.html").read_text(encoding="utf-8")
        sources = re.findall(r'<img[^>]* src="([^"]+)"', html)
        assert sources, f"docs/{page}.md shows no figure"
        for source in sources:
            assert (site / page / source).resolve().is_file(), (page, source)
    # The API reference is generated from the docstrings.
    api = (site / "api" / "envs" / "index.html").read_text(encoding="utf-8")
    assert "FormationGymVectorEnv" in api and "torchrl_env" in api


def test_readme_is_short_and_starts_its_quickstart_with_the_two_ci_commands():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.encode("utf-8")) <= 20_000
    after = readme.split("## Quickstart", 1)[1].lstrip("\n")
    assert after.startswith("```bash\n")
    commands = after.split("```bash\n", 1)[1].split("```", 1)[0].strip().split("\n")
    assert len(commands) == 2
    setup = 'pip install torch==2.13.0 || true) && pip install -e ".[all]"'
    assert all(setup in c for c in commands)
    assert commands[0].endswith("&& formation-bench")
    assert commands[1].endswith("&& python -m pytest --runslow")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "pip install torch==2.13.0" in ci and 'pip install -e ".[all]"' in ci
    assert "python -m pytest --runslow" in ci
    for phrase in ("target ≥", "target >="):
        assert phrase not in readme


def test_license_and_citation():
    assert (ROOT / "LICENSE").read_text(encoding="utf-8").startswith("MIT License")
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "MIT"
    paper = cff["preferred-citation"]
    assert paper["title"].startswith("Collision Avoidance in Formation Control")
    assert [a["family-names"] for a in paper["authors"]] == [
        "Hernandez-Martinez",
        "Aranda-Bricaire",
    ]
