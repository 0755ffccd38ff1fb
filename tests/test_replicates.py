"""The replicates table: rows from a run's files, the shipping rule, missing runs, bad specs."""

import json
from pathlib import Path

import pytest

from tsmask_lite.experiments import replicates as rep

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "configs/experiments/replicates.json"


def spec_with(names: list[str], shipped: str, extra: list[dict] = ()) -> dict:
    """The shipped spec cut down to the runs ``names`` (and ``extra`` runs), shipping ``shipped``."""
    spec = rep.load_spec(SPEC)
    spec["runs"] = [r for r in spec["runs"] if r["name"] in names] + list(extra)
    spec["shipped"] = shipped
    return spec


def test_rows_come_from_the_runs_files_and_pair_with_the_shipped_run():
    result = rep.replicates(spec_with(["seed 0", "seed 1", "seed 2"], "seed 0"), ROOT)
    rows = {r["name"]: r for r in result["runs"]}
    table1 = json.loads((ROOT / "data/results/replicates/seed0/table1.json").read_text())
    assert rows["seed 0"]["average_success"] == table1["average_success"]
    assert rows["seed 0"]["long_success"] == table1["suites"]["long"]
    lo, hi = rows["seed 0"]["long_interval"]
    assert lo < rows["seed 0"]["long_success"] < hi
    assert rows["seed 0"]["train_steps"] == 7500 and rows["seed 0"]["train_minutes"] > 0
    assert "paired_with_shipped" not in rows["seed 0"]
    paired = rows["seed 1"]["paired_with_shipped"]
    assert paired["a_only"] + paired["b_only"] + paired["both"] + paired["neither"] == table1["episodes"]
    assert all(r["validation_of"] == 170 for r in rows.values())
    summary = result["summary"]
    assert summary["long_success"]["min"] <= summary["long_success"]["median"] <= summary["long_success"]["max"]
    assert result["replicates"] == 3 and not result["missing"]


def test_the_rule_ships_the_most_validation_solved_and_a_tie_keeps_the_shipped_run():
    solved = {r["name"]: r["validation_solved"]
              for r in rep.replicates(spec_with(["seed 0", "seed 1", "seed 2"], "seed 0"), ROOT)["runs"]}
    assert solved["seed 0"] == solved["seed 2"] > solved["seed 1"]        # the data this test relies on
    assert rep.replicates(spec_with(["seed 0", "seed 2"], "seed 2"), ROOT)["chosen"] == "seed 2"
    assert rep.replicates(spec_with(["seed 0", "seed 2"], "seed 0"), ROOT)["chosen"] == "seed 0"
    assert rep.replicates(spec_with(["seed 1", "seed 2"], "seed 1"), ROOT)["chosen"] == "seed 2"


def test_a_run_without_its_files_is_listed_missing_and_targets_are_not_met_until_it_exists():
    absent = {"name": "seed 9", "recipe": "configs/policy.json", "seed": 9, "replicate": True,
              **{key: f"data/results/replicates/seed9/{key}.json" for key in rep.RUN_FILES}}
    result = rep.replicates(spec_with(["seed 0", "seed 2"], "seed 0", [absent]), ROOT)
    assert [m["name"] for m in result["missing"]] == ["seed 9"]
    assert result["replicates"] == 2 and result["summary"]["targets_met"] is False


def test_bad_specs_and_files_are_refused_by_name(tmp_path):
    spec = json.loads(SPEC.read_text())
    for broken, message in (({**spec, "shipped": "seed 7"}, "shipped run 'seed 7' is not one of"),
                            ({k: v for k, v in spec.items() if k != "rule"}, "has no 'rule'"),
                            ({**spec, "runs": [*spec["runs"], spec["runs"][0]]}, "run names repeat"),
                            ({**spec, "runs": [{"name": "x"}]}, "run 'x' has no recipe")):
        path = tmp_path / "spec.json"
        path.write_text(json.dumps(broken))
        with pytest.raises(ValueError, match=message):
            rep.load_spec(path)
    validation = json.loads((ROOT / spec["runs"][0]["validation"]).read_text())
    (tmp_path / "validation_as_table1.json").write_text(json.dumps(validation))
    run = {**spec["runs"][0], "table1": str(tmp_path / "validation_as_table1.json")}
    with pytest.raises(ValueError, match="not the Table I command"):
        rep.run_row(run, ROOT)


def test_the_command_writes_the_table(tmp_path):
    out = tmp_path / "replicates.json"
    rep.main(["--config", str(SPEC), "--json", str(out)])
    result = json.loads(out.read_text())
    assert result["recipe"] == "configs/policy.json" and result["command"].endswith(str(out))
    assert {r["name"] for r in result["runs"]} | {m["name"] for m in result["missing"]} == \
        {r["name"] for r in json.loads(SPEC.read_text())["runs"]}
