"""lab/scripts/recipe_search.py's command line: usage on --help, a clear error (exit 2) on bad arguments."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "lab" / "scripts" / "recipe_search.py"


@pytest.fixture(scope="module")
def recipe_search():
    spec = importlib.util.spec_from_file_location("recipe_search", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_help_prints_the_usage(recipe_search, capsys):
    assert recipe_search.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "NAME STYLE CATEGORY" in out and "--compare OUT.png" in out


@pytest.mark.parametrize("argv, says", [
    ([], "expected NAME STYLE CATEGORY JSON"),
    (["A1", "striped", "cake"], "expected NAME STYLE CATEGORY JSON"),
    (["--compare", "out.png", "striped", "cake"], "expected NAME STYLE CATEGORY JSON"),
    (["--compare", "out.png", "striped", "cake", "shipped.pt"], "each checkpoint is LABEL=CKPT.pt"),
    (["A1", "striped", "cake", "{steps: 200}"], "must be a JSON object"),
    (["A1", "striped", "cake", "[1, 2]"], "must be a JSON object"),
])
def test_bad_arguments_give_a_clear_error(recipe_search, capsys, argv, says):
    assert recipe_search.main(argv) == 2
    assert says in capsys.readouterr().err
