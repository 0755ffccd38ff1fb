"""The project's set-up: environment.yml agrees with pyproject.toml, notebooks are committed clean,
CI runs the README's test command, every public function is documented, imports flow one way."""

import ast
import importlib
import inspect
import json
import pkgutil
import re
from pathlib import Path

import pytest
import yaml

try:
    import tomllib
except ModuleNotFoundError:          # Python 3.10
    import tomli as tomllib
from packaging.requirements import Requirement

import tsmask_lite

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def _pyproject_requirements() -> dict[str, Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    extras = re.search(r"install -e '\.\[([^\]]+)\]'", (ROOT / "Makefile").read_text()).group(1)
    for extra in extras.split(","):                          # the extras `make setup` installs
        reqs += project["optional-dependencies"][extra]
    return {Requirement(r).name.lower(): Requirement(r) for r in reqs}


def _environment_requirements() -> dict[str, Requirement]:
    env = yaml.safe_load((ROOT / "environment.yml").read_text())
    pip = next(d["pip"] for d in env["dependencies"] if isinstance(d, dict) and "pip" in d)
    return {Requirement(r).name.lower(): Requirement(r) for r in pip if not r.startswith("-e")}


def _makefile_torch_pin() -> str:
    match = re.search(r"^TORCH_VERSION\s*:?=\s*(\S+)", (ROOT / "Makefile").read_text(), re.M)
    assert match, "Makefile must define TORCH_VERSION"
    return match.group(1)


def test_environment_yml_matches_pip_setup():
    py, env = _pyproject_requirements(), _environment_requirements()
    assert set(env) == set(py), f"only in environment.yml: {set(env) - set(py)}; only in pyproject: {set(py) - set(env)}"
    for name, req in env.items():
        if name == "torch":
            continue
        assert req.specifier == py[name].specifier, f"{name}: {req.specifier} vs pyproject {py[name].specifier}"
    pin = _makefile_torch_pin()
    assert str(env["torch"].specifier) == f"=={pin}", "environment.yml must pin torch as the Makefile does"
    assert py["torch"].specifier.contains(pin), f"pyproject's torch range must admit the pin {pin}"


def test_installed_torch_is_the_pinned_one():
    import torch
    assert torch.__version__.split("+")[0] == _makefile_torch_pin()


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_committed_without_outputs(path):
    nb = json.loads(path.read_text())
    dirty = [i for i, c in enumerate(nb["cells"])
             if c["cell_type"] == "code" and (c.get("outputs") or c.get("execution_count") is not None)]
    assert not dirty, f"{path.name}: code cells {dirty} carry outputs or execution counts; clear them"


TEXT_FORMAT = "ipynb,text//py:percent"      # notebooks/NAME.ipynb <-> notebooks/text/NAME.py


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_and_its_text_form_agree(path):
    """Every notebook is paired with a jupytext percent script (the reviewable diff); `make
    notebooks` syncs them. A pair whose cells differ means one side was edited without the sync."""
    import jupytext

    nb = json.loads(path.read_text())
    assert nb["metadata"].get("jupytext", {}).get("formats") == TEXT_FORMAT, \
        f"{path.name}: pair it with `jupytext --set-formats {TEXT_FORMAT} {path}`"
    text = path.parent / "text" / f"{path.stem}.py"
    assert text.exists(), f"{text} is missing: run `make notebooks`"
    cells = [(c["cell_type"], "".join(c["source"]).strip()) for c in nb["cells"]]
    paired = [(c.cell_type, c.source.strip()) for c in jupytext.read(text).cells]
    assert paired == cells, f"{path.name} and {text.name} differ: run `make notebooks` (jupytext --sync)"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_style(path):
    cells = json.loads(path.read_text())["cells"]
    first, last = "".join(cells[0]["source"]), "".join(cells[-1]["source"])
    assert cells[0]["cell_type"] == "markdown" and first.startswith("# "), "open with a title"
    assert "learn" in first.lower(), "say what the student will learn"
    assert "**Time:**" in first and "**Needs:**" in first, "say how long it takes and what it needs from earlier notebooks"
    assert "**Next:**" in last, "end with the next step"
    assert cells[-1]["cell_type"] == "markdown" and "summary" in last.lower(), "end with a summary"
    code = ["".join(c["source"]) for c in cells if c["cell_type"] == "code"]
    assert "fast_mode()" in code[0], "the first code cell is the setup cell with the fast-mode switch"
    assert sum("assert " in c for c in code) >= len(code) // 2, "most steps end with an assert"


def test_notebooks_follow_the_course_map():
    stems = [p.stem for p in NOTEBOOKS]
    order = [name for name, _ in tsmask_lite.COURSE_MAP]
    assert stems, "no notebooks found"
    assert all(s in order for s in stems), f"notebooks missing from COURSE_MAP: {set(stems) - set(order)}"
    assert stems == [s for s in order if s in stems]


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    section = re.search(r"^## (?:Quick start|Set up)\n(.*?)(?=^## |\Z)", readme, re.S | re.M)
    assert section, "README needs a '## Quick start' (or '## Set up') section with the two commands"
    commands = re.findall(r"```(?:bash|sh)?\n(.*?)```", section.group(1), re.S)
    lines = [line.split("#", 1)[0].strip() for block in commands for line in block.splitlines()]
    lines = [line for line in lines if line]
    assert len(lines) == 2, f"the set-up section must be two commands, found {lines}"
    test_command = lines[1]
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert test_command in ci, f".ci/run must run the README's test command {test_command!r}"


def _modules():
    return sorted(m.name for m in pkgutil.walk_packages(tsmask_lite.__path__, "tsmask_lite."))


@pytest.mark.parametrize("name", _modules())
def test_public_api_is_documented(name):
    module = importlib.import_module(name)
    assert module.__doc__, f"{name} has no module docstring"
    for attr, obj in vars(module).items():
        if attr.startswith("_") or getattr(obj, "__module__", None) != name:
            continue
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert obj.__doc__, f"{name}.{attr} has no docstring"
        if inspect.isclass(obj):
            for meth, fn in vars(obj).items():
                if not meth.startswith("_") and inspect.isfunction(fn):
                    assert fn.__doc__, f"{name}.{attr}.{meth} has no docstring"


# The import graph flows one way, by layers: each layer may import only the layers listed for it.
# The method (the paper's concepts, top-level modules) sits on the utilities; the robot pipeline on
# the method and the environments; course helpers may use the pipeline; experiment tools are
# leaves (only the command entry modules import them). Inside a layer the graph has no cycles,
# and the bottom of the method (tokenizer, masking) imports nothing.
LAYERS = {
    "root": set(),                                      # tsmask_lite/__init__.py: version, course map
    "utils": {"root", "utils"},
    "method": {"utils", "method"},
    "envs": {"utils", "envs"},
    "pipeline": {"utils", "method", "envs", "pipeline"},
    "course": {"utils", "method", "envs", "pipeline", "course"},
    "experiments": {"utils", "method", "envs", "pipeline", "experiments"},
    "commands": {"pipeline", "experiments"},            # python -m tsmask_lite.{collect,train,evaluate,bench}
}
COMMANDS = ("collect", "train", "evaluate", "bench")
BOTTOM = ("tsmask_lite.tokenizer", "tsmask_lite.masking")


def layer_of(name: str) -> str:
    parts = name.split(".")
    if len(parts) == 1:
        return "root"
    if parts[1] in LAYERS:
        return parts[1]
    return "commands" if parts[1] in COMMANDS and len(parts) == 2 else "method"


def _imports(name: str) -> set[str]:
    tree = ast.parse(Path(importlib.import_module(name).__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("tsmask_lite"):
            imported.add(node.module)
        elif isinstance(node, ast.Import):
            imported |= {a.name for a in node.names if a.name.startswith("tsmask_lite")}
    return imported


@pytest.mark.parametrize("name", _modules())
def test_import_graph_flows_one_way(name):
    allowed = LAYERS[layer_of(name)]
    wrong = {m for m in _imports(name) if layer_of(m) not in allowed}
    assert not wrong, f"{name} ({layer_of(name)}) imports {sorted(wrong)} from layers it may not use"
    if name in BOTTOM:
        assert not _imports(name), f"{name} is the bottom of the method and must import nothing from tsmask_lite"


def test_import_graph_has_no_cycles_and_the_policy_does_not_know_the_baselines():
    modules = set(_modules())
    graph = {name: {m for m in _imports(name) if m in modules} for name in modules}
    done, active = set(), []

    def visit(node):
        assert node not in active, f"import cycle: {' -> '.join(active[active.index(node):] + [node])}"
        if node in done:
            return
        active.append(node)
        for nxt in graph[node]:
            visit(nxt)
        active.pop()
        done.add(node)

    for name in graph:
        visit(name)
    assert "tsmask_lite.baselines" not in graph["tsmask_lite.pipeline.policy"]
    assert {layer_of(n) for n in graph} | {"root"} == set(LAYERS), "every layer holds a module"
