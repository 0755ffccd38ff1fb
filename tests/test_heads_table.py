"""The heads table: rows on the same layouts, facts from their checkpoints, pairing with the reference."""

import json

import pytest

from test_policy_and_train import tiny_config
from tsmask_lite.experiments.heads_table import heads_table, main, recipe_file
from tsmask_lite.pipeline.train import train

TASKS = ["spatial/left_cube_in_bin", "object/red_cube_in_bin"]


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("heads")
    paths = {}
    for head in ("tsmask", "regression"):
        extra = {} if head == "tsmask" else {"aux_weight": 0.0, "aq_summary": False}
        train(tiny_config(root / head, head=head, steps=2, checkpoint_every=2, **extra), progress=False,
              command=f"python -m tsmask_lite.train --config configs/tiny_{head}.json")
        paths[head] = root / head / "policy.safetensors"
    return paths


def evaluation(checkpoint, failed, seed=0, episodes=4):
    """An evaluate summary of two tasks, 4 layouts each, the given layouts failed per task."""
    rates = {t: 1 - len(f) / episodes for t, f in zip(TASKS, failed)}
    return {"checkpoint": str(checkpoint), "decoding": {"execute": 2}, "seed": seed, "episodes_per_task": episodes,
            "tasks": rates, "suites": {t.split("/")[0]: r for t, r in rates.items()},
            "average_success": sum(rates.values()) / 2, "intervals": {}, "episodes": 2 * episodes,
            "failed_seeds": dict(zip(TASKS, failed)), "command": "python -m tsmask_lite.evaluate ..."}


def test_rows_are_paired_with_the_reference_and_carry_their_checkpoints_facts(checkpoints):
    rows = {"tsmask": evaluation(checkpoints["tsmask"], [[1], []]),
            "regression": evaluation(checkpoints["regression"], [[1, 2, 3], [7]]),
            "tsmask_greedy": {**evaluation(checkpoints["tsmask"], [[0, 1], [0]]), "decoding": {"greedy": True}}}
    table = heads_table(rows, "tsmask", repeats=2)
    assert table["steps"] == 2 and table["data"] == "data/sample"
    assert set(table["heads"]) == {"tsmask", "regression", "tsmask_greedy"}
    head = table["heads"]["regression"]
    assert head["config"] == "configs/tiny_regression.json" and head["latency_ms"] > 0 and head["params"] > 1000
    assert head["decoding"] == {"execute": 2} and head["train_minutes"] >= 0
    assert head["head"] == "regression" and table["heads"]["tsmask"]["head"] == "tsmask"
    # one training step timed per checkpoint: the two rows decoding one checkpoint share it
    steps = {name: row["train_step_ms"] for name, row in table["heads"].items()}
    assert all(ms > 0 for ms in steps.values()) and steps["tsmask_greedy"] == steps["tsmask"]
    assert "recipe" not in head and head["checkpoint"] == str(checkpoints["regression"])
    assert head["train_command"] == "python -m tsmask_lite.train --config configs/tiny_regression.json"
    paired = table["paired"]["regression-tsmask"]
    # regression failed 2, 3 of the first task and 7 of the second that tsmask solved; nothing the other way
    assert (paired["a_only"], paired["b_only"], paired["neither"], paired["both"]) == (0, 3, 1, 4)
    assert paired["average_success"] == pytest.approx(-0.375) and paired["suites"]["object"] == pytest.approx(-0.25)


def test_rows_on_other_layouts_or_recipes_are_refused(checkpoints, tmp_path):
    base = evaluation(checkpoints["tsmask"], [[], []])
    with pytest.raises(ValueError, match="seed 1, the reference with 0"):
        heads_table({"tsmask": base, "other": evaluation(checkpoints["regression"], [[], []], seed=1)}, "tsmask")
    with pytest.raises(ValueError, match="reference row 'nope'"):
        heads_table({"tsmask": base}, "nope")
    longer = tmp_path / "longer"
    train(tiny_config(longer, steps=3, checkpoint_every=3), progress=False)
    with pytest.raises(ValueError, match="different steps"):
        heads_table({"tsmask": base, "longer": evaluation(longer / "policy.safetensors", [[], []])}, "tsmask")
    (tmp_path / "a.json").write_text(json.dumps(base))
    with pytest.raises(SystemExit):
        main(["--row", "tsmask", "--reference", "tsmask", "--json", str(tmp_path / "t.json")])
    with pytest.raises(SystemExit):
        main(["--row", f"tsmask={tmp_path / 'missing.json'}", "--reference", "tsmask", "--json", str(tmp_path / "t.json")])


def test_the_recipe_file_is_read_from_the_training_command():
    assert recipe_file({"command": "python -m tsmask_lite.train --config configs/policy.json --steps 5"}) == \
        "configs/policy.json"
    assert recipe_file({"command": "python -m tsmask_lite.train --steps 5"}) is None and recipe_file({}) is None
