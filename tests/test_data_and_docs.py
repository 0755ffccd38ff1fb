"""What ships under data/ and what the documents say about it.

- Every file under ``data/`` is named by a notebook, test, config, document or package module (by its path, a
  folder above it, or a glob / brace pattern), so nothing ships that nobody reads.
- Every number in a *checked* table of README.md and RESULTS.md equals its JSON. A checked table is a
  markdown table on the line after a comment ``<!-- check: KIND [FILE] -->``; KIND says how its rows map to the
  JSON (see ``CHECKERS``). A cell's number is compared at the precision it is written with, so the text can round
  as it likes but cannot drift from the file. Columns the checker does not know are left alone.
- README.md stays short, and nothing in the repository points at a file outside it.
"""
from __future__ import annotations

import fnmatch
import itertools
import json
import re
import statistics
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCUMENTS = ("README.md", "RESULTS.md")
SUITES = ("spatial", "object", "goal", "long")
NUMBER = re.compile(r"[+-]?\d+(?:\.\d+)?")
PATH = re.compile(r"data/[\w./{}*,\-]*[\w/*}]")
TOO_BROAD = {"data", "data/results", "data/checkpoints"}     # naming these does not name the files in them


# ----------------------------------------------------------------------------------------------- helpers
def expand_braces(pattern: str) -> list[str]:
    """``a/{b,c}/d_{1,2}.json`` -> the four paths (no nesting)."""
    parts = re.split(r"(\{[^{}]*\})", pattern)
    options = [p[1:-1].split(",") if p.startswith("{") else [p] for p in parts]
    return ["".join(choice) for choice in itertools.product(*options)]


def data_files() -> list[str]:
    """The files under data/ that the repository holds (tracked or about to be: git's view), cache excluded."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "data"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.split()
        files = [f for f in out if (ROOT / f).is_file()]
    except (OSError, subprocess.CalledProcessError):     # not a git checkout: every file but the cache
        files = [str(p.relative_to(ROOT)) for p in (ROOT / "data").rglob("*") if p.is_file()]
    return sorted(f for f in files if not f.startswith("data/cache/"))


def notebook_text(path: Path) -> str:
    return "\n".join("".join(cell["source"]) for cell in json.loads(path.read_text())["cells"])


def referencing_texts() -> dict[str, str]:
    """What may name a data file: notebooks, tests, configs, documents and the package's sources."""
    paths = [*ROOT.glob("notebooks/*.ipynb"), *ROOT.glob("tests/**/*.py"), *ROOT.glob("configs/**/*.json"),
             *(ROOT / d for d in DOCUMENTS), *ROOT.glob("docs/**/*.md"), *ROOT.glob("tsmask_lite/**/*.py")]
    return {str(p.relative_to(ROOT)): notebook_text(p) if p.suffix == ".ipynb" else p.read_text()
            for p in paths if p.is_file()}


def covers(reference: str, file: str) -> bool:
    """Whether a path, folder or pattern written in a text names ``file``."""
    for ref in expand_braces(reference.rstrip(".,;:)")):
        ref = ref.rstrip("/")
        literal = re.split(r"[*?\[]", ref)[0].rstrip("/")
        if literal in TOO_BROAD or ref in TOO_BROAD:
            continue
        if any(c in ref for c in "*?["):
            if fnmatch.fnmatch(file, ref) or fnmatch.fnmatch(file, ref + "/*"):
                return True
        elif file == ref or file.startswith(ref + "/"):
            return True
    return False


def resolve(cell: str) -> list[Path]:
    """The files a table cell names (paths in backticks, braces and globs expanded)."""
    files = []
    for reference in PATH.findall(cell):
        for pattern in expand_braces(reference):
            matched = sorted(ROOT.glob(pattern)) if any(c in pattern for c in "*?[") else [ROOT / pattern]
            assert matched and all(p.is_file() for p in matched), f"{cell!r} names {pattern}, which does not exist"
            files += matched
    return files


def load(path: Path):
    if path.suffix == ".jsonl":
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return json.loads(path.read_text())


def numbers(cell: str) -> list[str]:
    return NUMBER.findall(cell.replace("\u2212", "-"))


def agrees(shown: str, value: float) -> bool:
    """``shown`` (a number as written) is ``value`` rounded to as many decimals as it shows."""
    decimals = len(shown.split(".")[1]) if "." in shown else 0
    return abs(float(shown) - value) <= 0.5 * 10 ** -decimals + 1e-9


def check_numbers(where: str, cell: str, expected: list[float]) -> None:
    shown = numbers(cell)
    assert len(shown) == len(expected), f"{where}: {cell!r} should show {len(expected)} number(s): {expected}"
    for s, value in zip(shown, expected):
        assert agrees(s, value), f"{where}: {cell!r} says {s}, its JSON gives {value:.6g}"


def percent(rate: float) -> float:
    return 100 * rate


def checked_tables(document: str) -> list[tuple[str, list[str], list[str], list[dict[str, str]]]]:
    """(kind, arguments, header, rows) of every checked table in ``document``."""
    lines = (ROOT / document).read_text().splitlines()
    tables = []
    for i, line in enumerate(lines):
        marker = re.fullmatch(r"\s*<!--\s*check:\s*(.*?)\s*-->\s*", line)
        if not marker:
            continue
        kind, *arguments = marker.group(1).split()
        j = i + 1
        while j < len(lines) and not lines[j].strip():
            j += 1
        block = []
        while j < len(lines) and lines[j].lstrip().startswith("|"):
            block.append(lines[j])
            j += 1
        assert len(block) >= 3, f"{document} line {i + 1}: '{marker.group(1)}' is not followed by a table"
        def split(row):
            return [c.strip() for c in row.strip().strip("|").split("|")]

        header = split(block[0])
        rows = [dict(zip(header, split(row))) for row in block[2:]]
        assert all(len(split(row)) == len(header) for row in block[2:]), f"{document} line {i + 1}: ragged table"
        tables.append((kind, arguments, header, rows))
    return tables


def column(row: dict[str, str], *names: str) -> str | None:
    for name in names:
        for key, value in row.items():
            if key.lower() == name.lower():
                return value
    return None


# ---------------------------------------------------------------------------------------------- checkers
def evaluation_sets(files: list[Path]) -> dict[str, dict]:
    """An ``evaluate`` JSON by the layouts it ran: Table I's (seed 0), validation (seed 1000, all 12 tasks) or
    the weak-task validation set (seed 1000, fewer tasks)."""
    sets = {}
    for path in files:
        run = load(path)
        kind = "test" if run["seed"] == 0 else "validation" if len(run["tasks"]) == 12 else "weak"
        assert kind not in sets, f"{path} and another file are both {kind} runs"
        sets[kind] = run
    return sets


def distinct_successes(validation: dict, weak: dict) -> int:
    """Successes over the distinct validation episodes: the weak-task set replaces those tasks' validation runs."""
    return (sum(round(validation["episodes_per_task"] * r) for t, r in validation["tasks"].items() if t not in weak["tasks"])
            + sum(round(weak["episodes_per_task"] * r) for r in weak["tasks"].values()))


def median_bench(files: list[Path]) -> dict[str, float]:
    runs = [load(p) for p in files]
    keys = [k for k, v in runs[0].items() if isinstance(v, (int, float))]
    return {k: statistics.median(run[k] for run in runs) for k in keys if all(k in run for run in runs)}


def run_column(name, cell, sets, test, full_test, shipped, bench, head):
    """The numbers a ``runs`` table cell should show (None: not a checked column); KeyError: no such run."""
    from tsmask_lite.pipeline.evaluate import paired_comparison

    def need(kind):
        if sets.get(kind) is None:
            raise KeyError(kind)
        return test if kind == "test" else sets[kind]

    if name in ("table i (%)", "success (%)"):
        return [percent(need("test")["average_success"])]
    if name in ("95% interval", "table i interval"):
        return [percent(x) for x in need("test")["intervals"]["average"]]
    if name.removesuffix(" (%)") in SUITES:
        return [percent(need("test")["suites"][name.removesuffix(" (%)")])]
    if name.removesuffix(" interval") in SUITES:
        return [percent(x) for x in need("test")["intervals"][name.removesuffix(" interval")]]
    if name == "validation (%)":
        return [percent(need("validation")["average_success"])]
    if name == "weak tasks (%)":
        return [percent(need("weak")["average_success"])]
    if name == "of 170":
        return [distinct_successes(need("validation"), need("weak"))]
    if name in ("only shipped / only this", "mcnemar p"):
        need("test")
        if not numbers(cell):      # the shipped run's own row
            return None
        paired = paired_comparison(shipped, full_test)
        return [paired["a_only"], paired["b_only"]] if name.startswith("only") else [paired["p_value"]]
    if name == "ms per chunk" and numbers(cell):
        key = next(k for prefix, k in (("ts-mask", "remask_ms"), ("autoregressive", "ar_ms"),
                                       ("regression", "regression_ms")) if prefix in head)
        return [bench[key]]
    return None


def check_runs(where, arguments, rows):
    """One row per trained policy and decoding setting; its ``JSON`` cell names its evaluation files. The
    McNemar columns pair each row's Table I with the shipped policy's, or with ``reference=FILE``'s."""
    from tsmask_lite.pipeline.evaluate import first_episodes

    options = dict(a.split("=", 1) for a in arguments)
    shipped = load(ROOT / options.get("reference", "data/results/table1.json"))
    bench = median_bench(resolve(options["bench"])) if "bench" in options else None
    cited = []
    for row in rows:
        label = f"{where}, row '{next(iter(row.values()))}'"
        files = resolve(column(row, "JSON") or "")
        assert files, f"{label}: no JSON named"
        cited += files
        sets = evaluation_sets(files)
        head = next(iter(row.values())).lower()
        test = full_test = sets.get("test")
        layouts = column(row, "layouts per task")
        if layouts is not None and test is not None:
            test = {**first_episodes(test, int(layouts)), "seed": test["seed"], "episodes_per_task": int(layouts),
                    "failed_seeds": test["failed_seeds"]}
        for header, cell in row.items():
            name = header.lower()
            try:
                expected = run_column(name, cell, sets, test, full_test, shipped, bench, head)
            except KeyError:       # the row has no run of that set: the cell must not show a number
                assert not numbers(cell), f"{label}: '{header}' shows {cell!r} but the row names no JSON for it"
                continue
            if expected is not None:
                check_numbers(label, cell, expected)
    return cited


def check_suites(where, arguments, rows):
    """Rows are the suites, tasks or ``average`` of one ``evaluate`` JSON (the marker's FILE); a task's
    ``mean return`` is its mean episode return."""
    path = resolve(arguments[0])[0]
    run = load(path)
    for row in rows:
        key = next(iter(row.values())).strip("` *")
        label = f"{where}, row '{key}'"
        rate = run["average_success"] if key == "average" else run["suites"].get(key, run["tasks"].get(key))
        assert rate is not None, f"{label}: not a suite or task of {path}"
        per_task = run["episodes_per_task"]
        episodes = run["episodes"] if key == "average" else per_task * (
            sum(t.startswith(key + "/") for t in run["tasks"]) if key in run["suites"] else 1)
        for header, cell in row.items():
            name = header.lower()
            if name == "success (%)":
                check_numbers(label, cell, [percent(rate)])
            elif name == "95% interval":
                check_numbers(label, cell, [percent(x) for x in run["intervals"][key]])
            elif name == "successes":
                check_numbers(label, cell, [round(rate * episodes), episodes])
            elif name == "mean return":          # a task's own; a suite or the average has none
                check_numbers(label, cell, [run["mean_return"][key]] if key in run["tasks"] else [])
    return [path]


def variant_rows(where, arguments, rows):
    """(path, JSON) of an ``ablations`` table, and per row its label, variant name and the row itself."""
    path = resolve(arguments[0])[0]
    table = load(path)
    labelled = []
    for row in rows:
        variant = next(iter(row.values())).strip("` ")
        label = f"{where}, variant '{variant}'"
        assert variant in table["variants"], f"{label}: not a variant of {path}"
        labelled.append((label, variant, row))
    return path, table, labelled


def check_ablation(where, arguments, rows):
    """Rows are the variants of one ``ablations`` JSON: offline MAE over seeds and the paired difference."""
    path, table, labelled = variant_rows(where, arguments, rows)
    for label, variant, row in labelled:
        stats, paired = table["variants"][variant], table["paired"].get(variant)
        for header, cell in row.items():
            name = header.lower()
            if name == "mae":
                check_numbers(label, cell, [stats["val_mae"]["mean"]])
            elif name == "mae 95% interval":
                check_numbers(label, cell, stats["val_mae"]["interval"])
            elif name == "within 2 bins":
                check_numbers(label, cell, [stats["val_within_2"]["mean"]])
            elif name in ("paired difference", "paired 95% interval"):
                if paired is None:
                    assert not numbers(cell), f"{label}: the first variant has no paired difference"
                    continue
                check_numbers(label, cell, [paired["mean"]] if name == "paired difference" else paired["interval"])
    return [path]


def check_closed_loop(where, arguments, rows):
    """Rows are the variants of an ``ablations --metric success`` JSON: per-seed success (%) and stage
    confusions, and the paired difference from the table's reference (in points)."""
    path, table, labelled = variant_rows(where, arguments, rows)
    for label, variant, row in labelled:
        stats = table["variants"][variant]
        paired = next((v for k, v in table["paired"].items() if k.startswith(variant + "-")), None)
        for header, cell in row.items():
            name = header.lower()
            if name == "seeds":
                check_numbers(label, cell, stats["seeds"])
            elif name in ("average (%)", "long (%)"):
                key = "average_success" if name.startswith("average") else "long_success"
                check_numbers(label, cell, [percent(x) for x in stats[key]])
            elif name == "long stage confusions":
                check_numbers(label, cell, stats["long_stage_confusions"])
            elif name.startswith("paired"):
                key = "average_success" if "average" in name else "long_success"
                if paired is None:
                    assert not numbers(cell), f"{label}: the reference variant has no paired difference"
                    continue
                shown = [percent(paired[key]["mean"])]
                if paired[key]["interval"] is not None:
                    shown += [percent(x) for x in paired[key]["interval"]]
                check_numbers(label, cell, shown)
    return [path]


BENCH_COLUMNS = {"remask (ms)": "remask_ms", "naive remask (ms)": "naive_remask_ms", "autoregressive (ms)": "ar_ms",
                 "regression (ms)": "regression_ms", "remask vs ar": "remask_vs_ar_speedup",
                 "cached vs naive": "cached_vs_naive_speedup", "real-time factor": "realtime_factor",
                 "host reference (ms)": "host_reference_ms", "execute": "execute",
                 "remask on onnx runtime (ms)": "remask_onnx_ms", "onnx vs eager": "onnx_vs_eager_speedup",
                 "real-time factor on onnx runtime": "realtime_factor_onnx"}


def check_bench(where, arguments, rows):
    """One row per ``bench`` JSON, or the median of several (a glob in the ``JSON`` cell)."""
    cited = []
    for row in rows:
        label = f"{where}, row '{next(iter(row.values()))}'"
        files = resolve(column(row, "JSON") or "")
        cited += files
        values = median_bench(files)
        for header, cell in row.items():
            key = BENCH_COLUMNS.get(header.lower())
            if key and key not in values:
                assert not numbers(cell), f"{label}: {header} is not in {files}"
            elif key:
                check_numbers(label, cell, [values[key]])
    return cited


def check_training(where, arguments, rows):
    """One row per training run: its log (``.jsonl``) or a JSON with ``logged_elapsed_s``."""
    cited = []
    for row in rows:
        label = f"{where}, row '{next(iter(row.values()))}'"
        files = resolve(column(row, "JSON") or "")
        assert len(files) == 1, f"{label}: name one log or JSON"
        cited += files
        data = load(files[0])
        if isinstance(data, list):
            last = data[-1]
            steps, elapsed, mae = last["step"], last["elapsed_s"], [r for r in data if "val_mae" in r][-1]["val_mae"]
        else:
            steps, elapsed, mae = data["steps"], data["logged_elapsed_s"], data["final_val_mae"]
        for header, cell in row.items():
            name = header.lower()
            expected = {"steps": steps, "minutes (logged)": elapsed / 60, "s/step": elapsed / steps,
                        "held-out mae": mae}.get(name)
            if expected is not None:
                check_numbers(label, cell, [expected])
    return cited


def check_expert(where, arguments, rows):
    path = resolve(arguments[0])[0]
    tasks = load(path)["tasks"]
    for row in rows:
        task = next(iter(row.values())).strip("` ")
        label = f"{where}, task '{task}'"
        for header, cell in row.items():
            if header.lower() == "success (%)":
                check_numbers(label, cell, [percent(tasks[task]["success_rate"])])
            elif header.lower() == "mean steps":
                check_numbers(label, cell, [tasks[task]["mean_steps"]])
    return [path]


def check_values(where, arguments, rows):
    """Rows of ``| what | value | key |``: ``key`` is a path into the JSON, ``a.b.0`` or ``a[x.y].b`` (brackets
    for a key with dots, numbers for list items); ``xF`` after it (a space before) compares F times the value
    (``x100``: a percentage, ``x1e-9``: giga). The JSON is the row's ``JSON`` cell if the table has one, else
    the marker's FILE."""
    default = resolve(arguments[0])[0] if arguments else None
    cited = []
    for row in rows:
        label = f"{where}, row '{next(iter(row.values()))}'"
        path = resolve(column(row, "JSON"))[0] if column(row, "JSON") else default
        cited.append(path)
        key = column(row, "key").strip("` ")
        factor = re.search(r" x(\S+)$", key)
        scale = float(factor.group(1)) if factor else 1
        key = key[:factor.start()] if factor else key
        value = load(path)
        for bracketed, plain in re.findall(r"\[([^\]]+)\]|([^.\[\]]+)", key.strip("` ")):
            part = bracketed or plain
            value = value[int(part)] if isinstance(value, list) else value[part]
        check_numbers(label, column(row, "value"), [scale * value])
    return cited


def check_scales(where, arguments, rows):
    """Rows of ``bench --scales``: ``scale``, ``batch`` and ``threads`` name a point of the marker's FILE; the
    ``(ms)`` columns are its medians, ``AR / ReMask`` their ratio, the ``error`` columns the cost model's
    prediction error in percent (predicted / measured - 1)."""
    path = resolve(arguments[0])[0]
    scales = {row["name"]: row for row in load(path)["scales"]}
    keys = {"remask": "remask_ms", "ar": "ar_ms", "regression": "regression_ms"}
    for row in rows:
        name = column(row, "scale").strip("` ")
        label = f"{where}, row '{name}'"
        assert name in scales, f"{label}: not a scale of {path}"
        batch, threads = int(column(row, "batch")), int(column(row, "threads"))
        point = next((p for p in scales[name]["points"] if p["batch"] == batch and p["threads"] == threads), None)
        assert point is not None, f"{label}: {path} has no point at batch {batch}, {threads} threads"
        for header, cell in row.items():
            words = header.lower().split()
            if words[-1] == "(ms)":
                check_numbers(label, cell, [point[keys[words[0]]]])
            elif header.lower() == "ar / remask":
                check_numbers(label, cell, [point["ar_vs_remask"]])
            elif words[-1] == "error":
                check_numbers(label, cell, [100 * point["prediction_error"][keys[words[0]]]])
            elif header.lower() == "parameters (m)":
                check_numbers(label, cell, [scales[name]["params"] / 1e6])
    return [path]


def check_heads(where, arguments, rows):
    """Rows of the heads table (the marker's FILE, ``experiments.heads_table``'s JSON): the first cell names the
    row's key in backticks; ``success (%)``, ``95% interval`` and the suites are its Table I run, ``ms per chunk``
    its latency, ``train step (ms)`` its timed training step, ``parameters (k)`` its size, ``execute`` its
    decoding's; ``paired (points)``, ``mcnemar p`` and ``solved only by this / only by the reference`` its paired
    comparison with the table's reference (empty on the reference's own row)."""
    path = resolve(arguments[0])[0]
    table = load(path)
    for row in rows:
        first = next(iter(row.values()))
        key = re.search(r"`([^`]+)`", first)
        assert key and key.group(1) in table["heads"], f"{where}, row {first!r}: no head of {path} named in backticks"
        name, head = key.group(1), table["heads"][key.group(1)]
        paired = table["paired"].get(f"{name}-{table['reference']}")
        label = f"{where}, row '{name}'"
        for header, cell in row.items():
            h = header.lower()
            expected = ([percent(head["average_success"])] if h == "success (%)" else
                        [percent(x) for x in head["intervals"]["average"]] if h == "95% interval" else
                        [percent(head["suites"][h.removesuffix(" (%)")])] if h.removesuffix(" (%)") in SUITES else
                        [head["latency_ms"]] if h == "ms per chunk" else
                        [head["train_step_ms"]] if h == "train step (ms)" else
                        [head["params"] / 1e3] if h == "parameters (k)" else
                        [head["decoding"]["execute"]] if h == "execute" else
                        [percent(paired["average_success"])] if h == "paired (points)" and paired else
                        [paired["p_value"]] if h == "mcnemar p" and paired else
                        [paired["a_only"], paired["b_only"]] if h == "solved only by this / only by the reference"
                        and paired else None)
            if expected is not None:
                check_numbers(label, cell, expected)
            elif h in ("paired (points)", "mcnemar p", "solved only by this / only by the reference"):
                assert not numbers(cell), f"{label}: the reference row shows {cell!r} under {header!r}"
    return [path]


CHECKERS = {"runs": check_runs, "scales": check_scales, "suites": check_suites, "ablation": check_ablation, "bench": check_bench,
            "training": check_training, "expert": check_expert, "values": check_values,
            "closed_loop": check_closed_loop, "heads": check_heads}

# Which files each document's checked tables must cite (so that a headline table cannot silently go unchecked).
REQUIRED = {
    "README.md": ["data/results/table1.json", "data/results/heads.json"],
    "RESULTS.md": ["data/results/table1.json", "data/results/heads.json", "data/results/ablation_masks.json", "data/results/ablation_unroll.json",
                   "data/results/ablation_bridge.json", "data/results/heads/tsmask_sampled.json",
                   "data/results/heads/tsmask_greedy.json", "data/results/heads/autoregressive_sampled.json",
                   "data/results/heads/autoregressive_greedy.json", "data/results/heads/regression.json",
                   "data/results/replicates/torchrun/table1.json", "data/results/replicates/seed1/table1.json",
                   "data/results/replicates/seed2/table1.json", "data/results/replicates/seed3/table1.json",
                   "data/results/replicates/seed0/table1.json", "data/results/replicates.json",
                   "data/results/bench/shipped_policy_run_1.json",
                   "data/results/shipped_decoding/temperature_2.0_execute_2_validation.json",
                   "data/results/expert_check.json", "data/results/dmc_expert_check.json",
                   "data/results/ablations_closed_loop.json",
                   "data/results/env_bench.json"],
}


# -------------------------------------------------------------------------------------------------- tests
def test_every_file_under_data_is_named_by_a_notebook_test_config_document_or_module():
    texts = referencing_texts()
    references = {ref for text in texts.values() for ref in PATH.findall(text)}
    unnamed = [f for f in data_files() if not any(covers(ref, f) for ref in references)]
    assert not unnamed, ("files under data/ that no notebook, test, config, document or tsmask_lite module names "
                         f"(name them, e.g. in RESULTS.md, or remove them): {unnamed}")


def test_the_reference_matcher_counts_paths_folders_and_patterns_but_not_all_of_data():
    assert covers("data/results/table1.json", "data/results/table1.json")
    assert covers("data/sample/episodes/", "data/sample/episodes/goal__blue_on_red__0000.npz")
    assert covers("data/results/replicates/{seed1,seed2}/table1.json", "data/results/replicates/seed2/table1.json")
    assert covers("data/results/bench/shipped_policy_run_*.json", "data/results/bench/shipped_policy_run_3.json")
    assert not covers("data/results/", "data/results/table1.json")
    assert not covers("data/results/*.json", "data/results/table1.json")
    assert not covers("data/results/table1.json", "data/results/table1.json.bak")


@pytest.mark.parametrize("document", DOCUMENTS)
def test_checked_tables_equal_their_json(document):
    tables = checked_tables(document)
    cited = set()
    for number, (kind, arguments, _, rows) in enumerate(tables, 1):
        assert kind in CHECKERS, f"{document}: unknown check kind {kind!r}"
        assert rows, f"{document}: checked table {number} ({kind}) has no rows"
        cited |= {str(p.relative_to(ROOT)) for p in CHECKERS[kind](f"{document}, table {number} ({kind})", arguments, rows)}
    missing = [f for f in REQUIRED[document] if f not in cited]
    assert not missing, f"{document} has no checked table citing {missing}"


def test_the_number_comparison_uses_the_written_precision():
    assert agrees("93.5", 93.5) and agrees("93.5", 93.46) and not agrees("93.5", 93.44)
    assert agrees("0.002", 0.0021) and not agrees("0.02", 0.0021)
    assert numbers("[91.2, 95.2]") == ["91.2", "95.2"] and numbers("+0.015 [-0.012, +0.042]") == ["+0.015", "-0.012", "+0.042"]


def test_every_data_path_the_documents_and_notebooks_name_exists():
    texts = {name: text for name, text in referencing_texts().items() if not name.startswith(("tests/", "tsmask_lite/"))}
    missing = []
    for name, text in texts.items():
        for reference in set(PATH.findall(text)):
            for pattern in expand_braces(reference.rstrip(".,;:)")):
                if pattern.startswith("data/cache"):     # made by the course's commands, git-ignored
                    continue
                found = any(ROOT.glob(pattern)) if any(c in pattern for c in "*?[") else (ROOT / pattern).exists()
                if not found:
                    missing.append(f"{name}: {pattern}")
    assert not missing, f"paths under data/ that are named but do not exist: {sorted(missing)}"


def test_readme_is_at_most_200_lines():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines; move results to RESULTS.md and decisions to docs/"


def test_nothing_in_the_repository_refers_to_files_outside_it():
    outside = ["DESIGN" + ".md", "PLATFORM" + "_NOTES.md", "../" + "shared"]     # split so this file passes itself
    paths = [*(ROOT / d for d in DOCUMENTS), ROOT / "Makefile", *ROOT.glob("docs/**/*.md"), *ROOT.glob("notebooks/*.ipynb"),
             *ROOT.glob("tsmask_lite/**/*.py"), *ROOT.glob("tests/**/*.py")]
    found = [f"{p.relative_to(ROOT)}: {name}" for p in paths if p.is_file()
             for name in outside if name in p.read_text()]
    assert not found, f"these files name files that are not in the repository: {found}"
