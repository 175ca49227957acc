"""The README is a front door: short, its two commands the ones CI runs and the CLI's default, its
copies of recipes and tables the same as the pages they were moved to."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
MAX_LINES = 250


def _commands() -> list[str]:
    """The indented command lines of the README's set-up section."""
    section = README.split("## Set-up", 1)[1].split("\n## ", 1)[0]
    return [line.strip() for line in section.splitlines() if line.startswith("    ")]


def test_the_readme_is_short():
    assert len(README.splitlines()) <= MAX_LINES, len(README.splitlines())


def test_the_test_command_is_the_one_ci_runs():
    """The README's second command installs the test extra and runs what .ci/run runs."""
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()
          if line.strip() and not line.lstrip().startswith("#")]
    assert ci[-1] == "python -m pytest -q", ci
    assert any(re.fullmatch(r'python -m pip install( --\S+)* -e "\.\[test\]"', line) for line in ci), ci
    install, test = _commands()[1].split(" && ")[-2:]
    assert install == 'pip install -e ".[test]"' and test == ci[-1], _commands()


def test_the_main_command_is_the_clis_default():
    """`tedhr run` with no option flies what the README says: scenario A with FC-ideal, FC and HC."""
    from tedhr_fmu.orchestrator.cli import build_parser
    from tedhr_fmu.orchestrator.run import select_configs
    commands = _commands()
    assert len(commands) == 2 and commands[0].endswith('pip install -e ".[test]" && tedhr run'), commands
    args = build_parser().parse_args(["run"])
    assert [c.name for c in select_configs(args)] == ["fc-ideal", "fc-A", "hc-A"]
    assert "scenario A with FC-ideal, FC and HC" in " ".join(README.split())


def test_the_readme_states_the_suites_duration():
    assert re.search(r"test suite takes about \d+ minutes", README)


def _sh_block_after(text: str, marker: str) -> list[str]:
    """The ```sh block after `marker`, as tests/test_fmus.py reads the README's native-host recipe."""
    block = text.split(marker, 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    return [line.strip() for line in block.strip().splitlines()]


def test_the_native_host_recipe_is_the_same_in_both_places():
    """tests/test_fmus.py runs the README's copy; docs/importing.md explains it: the same lines."""
    readme = _sh_block_after(README, "- Native hosts")
    importing = _sh_block_after((ROOT / "docs" / "importing.md").read_text(), "- Native hosts")
    assert readme == importing and readme[0].startswith("PY=") and readme[-1] == "your-tool ..."


def _table_after(text: str, header: str) -> list[str]:
    """The rows of the table whose header line is `header`, up to the first blank line."""
    lines = text.split(header + "\n", 1)[1].splitlines()
    return lines[:lines.index("")] if "" in lines else lines


def test_the_readme_table_is_the_reproduction_table():
    """The table beside the paper's is docs/reproduction.md's 500-run table, row for row."""
    header = "| | FC-ideal | FC-A | HC-A | FC-B | HC-B |"
    ours = _table_after(README, header)
    theirs = _table_after((ROOT / "docs" / "reproduction.md").read_text(), header)
    assert len(ours) == 10 and ours == theirs, (ours, theirs)  # the rule line and nine rows
