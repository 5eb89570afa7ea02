"""The student notebooks (notebooks/student/) are generated from the solution notebooks and stay in sync.

* regenerating them from the solutions' sources gives the committed files byte for byte (else: run
  ``python scripts/make_student_notebooks.py``);
* every unit 01-08 has at least one blank, each blank is followed by a check cell that calls
  ``artdeco_lite.teaching.check``, and the student version of a blank raises NotImplementedError and no longer
  holds the solution's lines;
* a solution's blank passes its check: ``make test`` runs every solution notebook under nbval, where a failing
  ``check`` raises (this file checks the structure, nbval the numbers; it stays fast);
* ``pytest --nbval-lax notebooks`` never collects notebooks/student/ (their blanks raise by design).
"""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from artdeco_lite.teaching import check

ROOT = Path(__file__).resolve().parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location("make_student_notebooks", ROOT / "scripts" / "make_student_notebooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


gen = _generator()
SOLUTIONS = gen.solution_notebooks()


def test_every_unit_has_a_solution_notebook():
    assert [p.name[:2] for p in SOLUTIONS] == gen.UNITS


def test_student_notebooks_are_up_to_date():
    wanted = gen.build()
    stale = [p.name for p, text in wanted.items() if not p.is_file() or p.read_text() != text]
    assert not stale, f"stale student notebooks {stale}: run `python scripts/make_student_notebooks.py`"
    extra = sorted(p.name for p in gen.STUDENT.glob("*.ipynb") if p not in wanted)
    assert not extra, f"student notebooks without a solution notebook: {extra}"


@pytest.mark.parametrize("path", SOLUTIONS, ids=lambda p: p.name[:2])
def test_each_blank_is_followed_by_a_check_cell(path):
    nb = json.loads(path.read_text())
    student_nb, blanks = gen.studentize(nb, path.name)
    assert blanks, f"{path.name}: no ### BEGIN SOLUTION block"
    student = {c["id"]: "".join(c["source"]) for c in student_nb["cells"]}
    cells = nb["cells"]
    for i in sorted({i for i, _ in blanks}):
        following = [c for c in cells[i + 1:] if c["cell_type"] == "code"]
        assert following, f"{path.name}: the blank in cell {i} is the last code cell"
        assert "check(" in "".join(following[0]["source"]), \
            f"{path.name}: the code cell after the blank in cell {i} (id {cells[i]['id']}) does not call check(...)"
        solution = "".join(cells[i]["source"])
        blank = student[cells[i]["id"]]
        assert "NotImplementedError(" in blank and gen.BEGIN not in blank and gen.END not in blank
        inside = solution.split(gen.BEGIN, 1)[1].split(gen.END, 1)[0].splitlines()[1:]
        assert not any(line.strip() and line in blank.splitlines() and not line.strip().startswith("#")
                       and len(line.strip()) > 25 for line in inside), f"{path.name}: solution lines left in the blank"


def test_student_versions_are_output_free_and_run_from_their_folder():
    for path in gen.STUDENT.glob("*.ipynb"):
        nb = json.loads(path.read_text())
        assert all(c.get("outputs", []) == [] and c.get("execution_count") is None
                   for c in nb["cells"] if c["cell_type"] == "code"), path.name
        assert 'Path("../outputs' not in "".join("".join(c["source"]) for c in nb["cells"]), path.name


def test_blank_source_keeps_indentation_and_hint():
    src = "def f(x):\n    ### BEGIN SOLUTION double it\n    y = 2 * x\n    return y\n    ### END SOLUTION\nprint(f(1))"
    out, hints = gen.blank_source(src)
    assert hints == ["double it"]
    assert out == ('def f(x):\n    # YOUR CODE HERE (2 lines in the solution)\n'
                   '    raise NotImplementedError("fill in double it")\nprint(f(1))')
    ns = {}
    exec(out.replace("print(f(1))", ""), ns)
    with pytest.raises(NotImplementedError, match="fill in double it"):
        ns["f"](1)
    with pytest.raises(ValueError):
        gen.blank_source("### BEGIN SOLUTION\nx = 1\n")


def test_check_helper(capsys):
    check("same", torch.ones(3), np.ones(3), exact=True)
    check("close", torch.tensor([1.0, 2.0]), [1.0, 2.0 + 1e-7])
    out = capsys.readouterr().out
    assert "exact: True" in out and "exact: False" in out and "close: True" in out
    with pytest.raises(AssertionError, match="differs"):
        check("far", torch.zeros(2), torch.ones(2))
    with pytest.raises(AssertionError, match="shape"):
        check("shape", np.zeros(2), np.zeros(3))
    with pytest.raises(AssertionError):
        check("bool", np.array([True, False]), np.array([True, True]), exact=True)


def test_nbval_does_not_collect_student_notebooks():
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "--nbval-lax",
                          str(ROOT / "notebooks")], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "01_coarse_shapes_and_masks.ipynb" in out.stdout
    assert "student" not in out.stdout


def test_pipeline_figure_names_every_stage():
    import matplotlib.pyplot as plt
    from artdeco_lite.ui.viz import pipeline_figure

    fig = pipeline_figure()
    text = " ".join(t.get_text() for t in fig.axes[0].texts)
    for part in ("coarse voxels", "G_d", "G_a", "v_m", "renderer", "CFG", "Eq. (1)", "Eq. (2)", "Eq. (3)", "backprop",
                 "fresh noise", "ISM", "DDIM inversion", "toy preset"):  # both SDS branches: the paper's, the toy's
        assert part in text, part
    assert all(t.get_fontsize() >= 8 for t in fig.axes[0].texts)  # readable in the notebook
    plt.close(fig)


def test_checks_report_every_failure_with_hints(capsys):
    from artdeco_lite.teaching import Checks, constant_ratio

    with pytest.raises(AssertionError) as e:
        with Checks() as c:
            assert c.check("ok", np.ones(3), np.ones(3))
            c.check("half", 2 * np.arange(1.0, 4.0), np.arange(1.0, 4.0), hints=[(np.arange(1.0, 4.0) * 2, "the 1/2 is missing")])
            c.check("sign", -np.arange(1.0, 4.0), np.arange(1.0, 4.0))
            c.check("factor", 3 * np.arange(1.0, 4.0), np.arange(1.0, 4.0))
            c.check("pred", np.zeros(2), np.ones(2), hints=[(lambda m, r: m.sum() == 0, "all zeros"), (lambda m, r: 1 / 0, "x")])
            c.check("text", "a better", "within noise", exact=True)
    msg = str(e.value)
    assert msg.startswith("5 checks failed") and "the 1/2 is missing" in msg and "sign is flipped" in msg
    assert "3 x the package's" in msg and "all zeros" in msg and "text:" in msg
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("ok ") and "| exact: True  | close: True  | max diff: 0.00e+00" in out
    assert "    hint: the 1/2 is missing" in out
    with Checks() as c:  # nothing raised when every check passes
        c.check("fine", torch.ones(2), torch.ones(2))
    r = constant_ratio(np.stack([np.ones(4), 2 * np.ones(4)]) * np.arange(1.0, 5.0), np.ones((2, 4)) * np.arange(1.0, 5.0), axis=0)
    assert np.allclose(r, [1, 2]) and constant_ratio(np.arange(1.0, 4.0), np.ones(3)) is None
