"""The notebooks once more with their exercises solved: every check says "correct" (docs/design.md, 7.3).

nbval runs the notebooks as committed, stubs untouched, so each check says "not attempted yet". Here each
stub cell (a code cell whose first line is ``# EXERCISE: <name>``) is replaced by an import of ``<name>``
from ``tsmask_lite.course.solutions``; the notebook then runs in fast mode, in notebooks/ as nbval runs
it, up to and including its last check cell (what follows uses no exercise), and the output of every
check cell must say "[correct]". So a student who solves an exercise is told so, and the solutions
shipped in the course are checked by the same checkers as the students' answers.
"""

from __future__ import annotations

import ast
import copy
import inspect
import re
from pathlib import Path

import nbformat
import pytest

from tsmask_lite.course import solutions

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
MARKER = re.compile(r"# EXERCISE: (\w+)")
WITH_EXERCISES = sorted(p for p in NOTEBOOKS.glob("[0-9][0-9]_*.ipynb") if not p.name.startswith("00_"))   # all but the welcome


def exercises(nb) -> list[tuple[int, int, str]]:
    """(stub cell index, check cell index, name) of each exercise: the check is the next code cell."""
    found = []
    for i, cell in enumerate(nb.cells):
        match = MARKER.fullmatch(cell.source.split("\n", 1)[0].strip()) if cell.cell_type == "code" else None
        if match:
            check = next(j for j in range(i + 1, len(nb.cells)) if nb.cells[j].cell_type == "code")
            found.append((i, check, match.group(1)))
    return found


def _read(path: Path):
    return nbformat.read(path, as_version=4)


@pytest.mark.parametrize("path", WITH_EXERCISES, ids=lambda p: p.stem)
def test_notebook_has_checked_exercises_with_solutions(path):
    nb = _read(path)
    found = exercises(nb)
    assert found, f"{path.name} has no exercise (a code cell starting '# EXERCISE: <name>')"
    own = {i for stub, check, _ in found for i in (stub, check)}
    for stub, check, name in found:
        tree = ast.parse(nb.cells[stub].source)
        defs = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == name]
        assert defs, f"{path.name}: the stub cell of {name!r} must define {name}()"
        assert any(isinstance(n, ast.Raise) for n in ast.walk(defs[0])), f"{name}: the stub raises NotImplementedError"
        solution = getattr(solutions, name, None)
        assert callable(solution), f"tsmask_lite/course/solutions.py has no {name}()"
        stub_args = [a.arg for a in defs[0].args.args]
        assert list(inspect.signature(solution).parameters) == stub_args, f"{name}: solution and stub signatures differ"
        source = nb.cells[check].source
        assert re.search(rf"check_\w+\({name}\)", source) and "print(result)" in source, \
            f"{path.name}: the cell after the stub of {name!r} must run and print its check"
        # later cells never use the exercise's name, so replacing the stub changes only its check
        used = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" and i not in own
                and re.search(rf"(?<![\w.]){name}\b", c.source)]
        assert not used, f"{path.name}: cells {used} use {name!r} outside its exercise"


@pytest.mark.parametrize("path", WITH_EXERCISES, ids=lambda p: p.stem)
def test_notebook_runs_with_the_solutions_and_every_check_says_correct(path, monkeypatch):
    from nbclient import NotebookClient

    nb = _read(path)
    found = exercises(nb)
    solved = copy.deepcopy(nb)
    for stub, _, name in found:
        solved.cells[stub].source = (f"# EXERCISE: {name}, solved (tsmask_lite/course/solutions.py)\n"
                                     f"from tsmask_lite.course.solutions import {name}  # noqa: F401")
    solved.cells = solved.cells[:max(check for _, check, _ in found) + 1]
    monkeypatch.setenv("TSMASK_FAST", "1")             # the kernel inherits it, and MUJOCO_GL (conftest.py)
    NotebookClient(solved, timeout=900, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    for _, check, name in found:
        printed = "".join(out.get("text", "") for out in solved.cells[check].outputs if out.output_type == "stream")
        assert "[correct]" in printed, f"{path.name}: the check of {name!r} with the solution printed {printed!r}"
