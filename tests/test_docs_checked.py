"""The docs are checked against the code: flags, links, anchors and pointers.

* Every flag of ``formation-bench``, ``formation-train`` and ``formation-paper`` (read
  from the real parser's usage) is documented, and every flag the docs give one of
  these commands exists.
* Every relative Markdown link of ``README.md`` and ``docs/*.md`` reaches a file, and
  its ``#anchor`` a heading of that file (ids as Python-Markdown's ``toc`` extension,
  which mkdocs uses, makes them).
* Every pointer in a docstring of the packages (``docs/x.md``, ``docs/x.md#anchor``,
  ``docs/x.md, "Heading"``, ``README, "Heading"``) reaches a file and heading of the
  repository; "DESIGN section N" points outside it and is refused.
"""

from __future__ import annotations

import ast
import contextlib
import io
import re
from functools import cache
from pathlib import Path

import pytest

markdown = pytest.importorskip("markdown")

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PACKAGES = ["formation_env", "baselines", "agents", "benchmarks"]
COMMANDS = {
    # command: (module of its main, the page that documents its options)
    "formation-bench": ("formation_env.bench.cli", "docs/benchmark.md"),
    "formation-train": ("agents.train", "docs/training.md"),
    "formation-paper": ("baselines.paper.cli", "docs/paper.md"),
}
FLAG = re.compile(r"(?<![\w-])--[a-z0-9][a-z0-9-]*")
COMMAND = re.compile(r"(?<![\w./-])(" + "|".join(COMMANDS) + r")(?![\w-])")
SHELL_BREAK = re.compile(r"&&|\|\||;|\|")
"""Where a shell line (or a table cell) stops being one command's arguments."""


def _usage(command: str) -> str:
    """The ``usage:`` paragraph that the command's real parser prints for --help."""
    import importlib

    main = importlib.import_module(COMMANDS[command][0]).main
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        main(["--help"])
    return out.getvalue().split("\n\n", 1)[0]


@cache
def parser_flags(command: str) -> frozenset[str]:
    """Every long option of ``command``, ``--help`` included."""
    return frozenset(FLAG.findall(_usage(command))) | {"--help"}


def _logical_lines(text: str) -> list[tuple[int, str, bool]]:
    """``(line number, line, in a code block)``, shell continuations joined."""
    lines, start, held, fenced = [], 0, "", False
    for number, line in enumerate(text.split("\n"), 1):
        if re.match(r"\s*(```|~~~)", line):
            fenced = not fenced
            continue
        if not held:
            start = number
        if line.rstrip().endswith("\\"):
            held += line.rstrip()[:-1] + " "
            continue
        lines.append((start, held + line, fenced))
        held = ""
    return lines


def _commands(part: str) -> list[tuple[str, str]]:
    """``(command, flag)`` for each flag after a command's name in one command line."""
    marks = [(m.start(), "command", m.group(1)) for m in COMMAND.finditer(part)]
    marks += [(m.start(), "flag", m.group(0)) for m in FLAG.finditer(part)]
    found, command = [], None
    for _, kind, value in sorted(marks):
        if kind == "command":
            command = value
        elif command is not None:
            found.append((command, value))
    return found


def documented_flags(text: str) -> list[tuple[int, str, str]]:
    """``(line, command, flag)`` for each flag written after a command's name.

    In a code block the whole line is a command line; in prose only an inline code
    span is (prose beside it may speak of another command). A flag belongs to the
    nearest command named before it, up to a shell break (``&&``, ``;``, ``|``):
    ``formation-bench --quick && pytest --runslow`` gives ``--quick`` to
    ``formation-bench`` and ``--runslow`` to no command.
    """
    found = []
    for number, line, fenced in _logical_lines(text):
        pieces = [line] if fenced else re.findall(r"`([^`]+)`", line)
        for piece in pieces:
            for part in SHELL_BREAK.split(piece):
                found += [(number, *pair) for pair in _commands(part)]
    return found


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.name


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_flag_of_the_parser_is_documented(command):
    page = ROOT / COMMANDS[command][1]
    on_page = set(FLAG.findall(page.read_text(encoding="utf-8")))
    elsewhere = {
        flag
        for other in PAGES
        for _, named, flag in documented_flags(other.read_text(encoding="utf-8"))
        if named == command
    }
    missing = sorted(parser_flags(command) - on_page - elsewhere - {"--help"})
    assert not missing, (
        f"{command} has flags the docs never mention: {', '.join(missing)}; document "
        f"them in {COMMANDS[command][1]}"
    )


def test_every_documented_flag_exists():
    wrong = []
    for page in PAGES:
        for number, command, flag in documented_flags(page.read_text(encoding="utf-8")):
            if flag not in parser_flags(command):
                wrong.append(f"{_rel(page)}:{number}: {command} has no {flag}")
    assert not wrong, "the docs give flags that the parser lacks:\n" + "\n".join(wrong)


def test_the_flag_reader_attributes_flags_to_their_command():
    text = (
        "Run `formation-bench --quick --out x && python -m pytest --runslow`, then\n"
        "```bash\nformation-train --scenario pair \\\n    --seed 3; mkdocs build --strict\n"
        "```\n`--quick` alone names no command, nor does formation-bench's --resume\n"
        "beside it in prose; `formation-paper --quick`, `--init-from` (another span).\n"
    )
    assert documented_flags(text) == [
        (1, "formation-bench", "--quick"),
        (1, "formation-bench", "--out"),
        (3, "formation-train", "--scenario"),
        (3, "formation-train", "--seed"),
        (7, "formation-paper", "--quick"),
    ]


def test_the_parsers_are_read_whole():
    # Guards the flag tests against an empty or truncated usage text.
    assert {"--controllers", "--resume", "--overwrite", "--no-plots"} <= parser_flags(
        "formation-bench"
    )
    assert {"--scenario", "--algo", "--total-timesteps"} <= parser_flags(
        "formation-train"
    )
    assert {"--quick", "--out", "--no-figures"} <= parser_flags("formation-paper")


# --- links and anchors -------------------------------------------------------------

LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
IMAGE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^\s*(```|~~~)")


@cache
def heading_ids(path: Path) -> frozenset[str]:
    """The ``id`` of every heading of a Markdown page, as mkdocs's ``toc`` makes it."""
    md = markdown.Markdown(extensions=["toc", "attr_list", "tables", "fenced_code"])
    md.convert(path.read_text(encoding="utf-8"))

    def walk(tokens):
        for token in tokens:
            yield token["id"]
            yield from walk(token["children"])

    return frozenset(walk(md.toc_tokens))


@cache
def heading_titles(path: Path) -> tuple[str, ...]:
    """The text of every heading of a Markdown page (inline code marks dropped)."""
    md = markdown.Markdown(extensions=["toc", "attr_list", "tables", "fenced_code"])
    md.convert(path.read_text(encoding="utf-8"))

    def walk(tokens):
        for token in tokens:
            yield re.sub(r"<[^>]+>", "", token["name"]).replace("&quot;", '"')
            yield from walk(token["children"])

    return tuple(walk(md.toc_tokens))


def _outside_code(text: str) -> list[tuple[int, str]]:
    """``(line number, line)`` of a page's lines outside fenced code blocks."""
    lines, fenced = [], False
    for number, line in enumerate(text.split("\n"), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            lines.append((number, re.sub(r"`[^`]*`", "", line)))
    return lines


def link_problems(page: Path) -> list[str]:
    """What is wrong with each relative link and image of ``page``."""
    problems = []
    for number, line in _outside_code(page.read_text(encoding="utf-8")):
        targets = LINK.findall(line) + IMAGE.findall(line)
        for target in targets:
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            where = f"{_rel(page)}:{number}: ({target})"
            if not file.exists():
                problems.append(f"{where}: no file {path}")
            elif anchor and file.suffix == ".md" and anchor not in heading_ids(file):
                problems.append(f"{where}: {file.name} has no heading #{anchor}")
    return problems


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_links_reach_files_and_headings(page):
    problems = link_problems(page)
    assert not problems, "broken links:\n" + "\n".join(problems)


def test_the_link_check_sees_a_broken_link(tmp_path):
    (tmp_path / "other.md").write_text("# Other\n\n## A heading, with `code`\n")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](other.md#a-heading-with-code) [here](#top) ![img](gone.png)\n\n"
        "# Top\n\n[bad](other.md#nowhere) [gone](missing.md) [web](https://x.org)\n"
        "```\n[in code](missing.md)\n```\n"
    )
    problems = [p.split(": (", 1)[1] for p in link_problems(page)]
    assert problems == [
        "gone.png): no file gone.png",
        "other.md#nowhere): other.md has no heading #nowhere",
        "missing.md): no file missing.md",
    ]


# --- pointers in docstrings --------------------------------------------------------

POINTER = re.compile(
    r"(?P<file>README(?:\.md)?|docs/[\w/.-]+?\.md)"
    r"(?:#(?P<anchor>[\w-]+)|,\s+\"(?P<title>[^\"]+)\")?"
)
DESIGN = re.compile(r"DESIGN(?:\.md)?,?\s+(?:section|§)\s*\d+", re.IGNORECASE)


def _docstrings(path: Path) -> list[tuple[int, str]]:
    """``(line, text)`` of the module's, its classes' and its functions' docstrings."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(
            node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)
        ):
            text = ast.get_docstring(node, clean=False)
            if text:
                line = node.body[0].lineno if node.body else 1
                found.append((line, text))
    return found


def pointer_problems(text: str, where: str) -> list[str]:
    """What is wrong with each pointer to a file or section in ``text``."""
    problems = [
        f"{where}: {m.group(0)!r} is not in the repository"
        for m in DESIGN.finditer(text)
    ]
    for match in POINTER.finditer(" ".join(text.split())):
        name = match.group("file")
        file = ROOT / ("README.md" if name.startswith("README") else name)
        if not file.is_file():
            problems.append(f"{where}: no file {name}")
        elif match.group("anchor") and match.group("anchor") not in heading_ids(file):
            problems.append(f"{where}: {name} has no heading #{match.group('anchor')}")
        elif match.group("title") and not any(
            title.startswith(match.group("title")) for title in heading_titles(file)
        ):
            problems.append(f"{where}: {name} has no heading {match.group('title')!r}")
    return problems


def test_docstrings_point_to_files_and_sections_that_exist():
    problems = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for line, text in _docstrings(path):
                problems += pointer_problems(text, f"{_rel(path)}:{line}")
    assert not problems, "dangling pointers in docstrings:\n" + "\n".join(problems)


def test_docs_pages_cite_no_missing_design_document():
    problems = []
    for page in PAGES:
        for number, line in _outside_code(page.read_text(encoding="utf-8")):
            problems += [
                f"{_rel(page)}:{number}: {m.group(0)!r} is not in the repository"
                for m in DESIGN.finditer(line)
            ]
    assert not problems, "\n".join(problems)


def test_the_pointer_check_sees_dangling_pointers():
    text = (
        "See DESIGN section 5, docs/nowhere.md, docs/environment.md#no-such-anchor,\n"
        'docs/environment.md, "No such heading" and README, "Quickstart".'
    )
    problems = [p.split(": ", 1)[1] for p in pointer_problems(text, "x")]
    assert problems == [
        "'DESIGN section 5' is not in the repository",
        "no file docs/nowhere.md",
        "docs/environment.md has no heading #no-such-anchor",
        "docs/environment.md has no heading 'No such heading'",
    ]
