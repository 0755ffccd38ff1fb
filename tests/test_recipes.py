"""Recipes are files: every shipped checkpoint's header comes from a file in configs/, and the
commands read those files."""

import dataclasses
from pathlib import Path

import pytest

from tsmask_lite.pipeline.config import TrainConfig, leaf_owners, train_config_from_file
from tsmask_lite.utils.checkpoint import load_checkpoint
from tsmask_lite.utils.recipe import load_recipe
from tsmask_lite.vlm import VLMConfig

CONFIGS = Path("configs")
POLICY_RECIPE = CONFIGS / "policy.json"
SHIPPED = Path("data/checkpoints/policy/tsmask_policy.safetensors")
TOY_VARIANTS = ("2d", "2d_no_unroll", "1d", "1d_matched")
# fields of the model configs that come from the data a run trains on, not from its recipe
DATA_DERIVED_VLM = {"vocab_size", "max_words", "proprio_mean", "proprio_std"}


def test_every_config_file_is_a_json_object_with_known_sections():
    files = sorted(CONFIGS.glob("*.json"))
    assert {f.name for f in files} >= {"policy.json", *(f"toy_{v}.json" for v in TOY_VARIANTS)}
    for path in files:
        sections = set(load_recipe(path)) - {"description", "decoding_chosen_on_validation"}
        assert sections and sections <= {"collect", "train", "toy"}, (path, sections)


def test_flag_names_are_unique_and_the_flat_form_round_trips():
    owners = leaf_owners()
    assert owners["data"] == ("data", "path") and owners["temperature"] == ("decoding", "temperature")
    config = train_config_from_file(POLICY_RECIPE)
    assert TrainConfig.from_dict(config.flat()) == config == TrainConfig.from_dict(config.to_dict())
    with pytest.raises(ValueError, match="unknown config field 'stpes'"):
        TrainConfig.from_dict({"stpes": 3})
    with pytest.raises(ValueError, match="unknown optim config field"):
        TrainConfig.from_dict({"optim": {"stpes": 3}})


def test_model_sizes_have_one_default():
    from tsmask_lite.action_expert import ExpertConfig
    from tsmask_lite.pipeline.config import ModelConfig
    from tsmask_lite.vlm import VLMConfig

    model, vlm, expert = ModelConfig(), VLMConfig(vocab_size=4), ExpertConfig()
    for name in ("width", "num_layers", "num_heads", "channels", "image_grid", "num_action_queries", "film",
                 "pooling", "conv_norm", "keypoints"):
        assert getattr(model, name) == getattr(vlm, name), name
    assert (model.width, model.T, model.layer_aligned) == (expert.width, expert.T, expert.layer_aligned)
    assert expert.cond_width == vlm.width


def test_the_shipped_policy_header_is_configs_policy_json():
    recipe = train_config_from_file(POLICY_RECIPE)
    _, meta = load_checkpoint(SHIPPED)
    trained_with = TrainConfig.from_dict(meta["training"]["config"])
    assert trained_with.override(out=recipe.out, threads=recipe.threads) == recipe      # threads: the machine's
    assert recipe.seed == trained_with.seed == 4, "the seed the replicates' rule chose"
    assert meta["decoding"] == dataclasses.asdict(recipe.decoding)
    assert (recipe.decoding.execute, recipe.decoding.temperature) == (2, 2.0)


def test_the_shipped_dmc_policy_header_is_configs_dmc_policy_json():
    """The dmc checkpoint was trained by its recipe (the wrist-view recipe at 30,000 steps) with
    execute 2, and carries the decoding chosen on validation afterwards (execute 8), the recipe's."""
    recipe = train_config_from_file(CONFIGS / "dmc_policy.json")
    _, meta = load_checkpoint(Path("data/checkpoints/dmc/policy.safetensors"))
    trained_with = TrainConfig.from_dict(meta["training"]["config"])
    chosen = meta["decoding_chosen_on_validation"]
    assert trained_with.decoding.execute == chosen["trained_with"]["execute"] == 2
    assert trained_with.override(out=recipe.out, threads=recipe.threads, execute=meta["decoding"]["execute"]) == recipe
    assert meta["decoding"] == dataclasses.asdict(recipe.decoding)
    assert (recipe.optim.steps, recipe.decoding.execute, meta["vlm"]["cameras"]) == (30000, 8, ["front", "left", "wrist"])
    assert (chosen["solved"], chosen["of"]) == (22, 30)


def test_the_dmc_regression_recipe_is_the_shipped_policys_but_for_the_head():
    policy, regression = (train_config_from_file(CONFIGS / f) for f in ("dmc_policy.json", "dmc_regression.json"))
    assert regression.model.head == "regression" and regression.decoding.execute == 8
    assert (regression.optim, regression.data, regression.seed) == (policy.optim, policy.data, policy.seed)


def test_a_few_steps_of_the_recipe_write_the_shipped_header_parts(tmp_path):
    from tsmask_lite.pipeline.train import train

    recipe = train_config_from_file(POLICY_RECIPE)
    short = {"data": "data/sample", "out": str(tmp_path / "run"), "steps": 2, "warmup_steps": 1, "batch_size": 8,
             "val_episodes_per_task": 0, "task_weights": "", "log_every": 1, "eval_every": 2,
             "checkpoint_every": 2, "threads": 1}
    train(recipe.override(**short), progress=False)
    _, written = load_checkpoint(tmp_path / "run" / "policy.safetensors")
    _, shipped = load_checkpoint(SHIPPED)
    assert written["decoding"] == shipped["decoding"]
    assert written["expert"] == shipped["expert"]
    written_vlm, shipped_vlm = (VLMConfig.from_dict(h["vlm"]).to_dict() for h in (written, shipped))   # defaults filled
    assert {k: v for k, v in written_vlm.items() if k not in DATA_DERIVED_VLM} == \
        {k: v for k, v in shipped_vlm.items() if k not in DATA_DERIVED_VLM}
    config = TrainConfig.from_dict(written["training"]["config"]).flat()
    assert {k: v for k, v in config.items() if k not in short} == \
        {k: v for k, v in recipe.flat().items() if k not in short}


def test_collect_reads_the_recipe_collect_section(monkeypatch, tmp_path):
    import tsmask_lite.pipeline.collect as collect

    seen = {}

    def fake_collect(out, tasks, episodes, seed, noise, image_size, workers, post_success_steps, cameras,
                     takeover=None, base=None):
        seen.clear()
        seen.update(out=str(out), episodes_per_task=episodes, seed=seed, noise=noise, image_size=image_size,
                    workers=workers, post_success_steps=post_success_steps,
                    **({} if cameras is None else {"cameras": cameras}),
                    **({} if takeover is None else {"takeover": takeover}),
                    **({} if base is None else {"base": str(base)}))
        return {"episodes": []}

    monkeypatch.setattr(collect, "collect", fake_collect)
    monkeypatch.setattr(collect, "configure_rendering", lambda: "egl")
    collect.main(["--config", str(POLICY_RECIPE)])
    assert seen == load_recipe(POLICY_RECIPE)["collect"]
    collect.main(["--config", str(POLICY_RECIPE), "--episodes-per-task", "3"])      # a flag still wins
    assert seen["episodes_per_task"] == 3
    wrist = CONFIGS / "dmc_wrist.json"
    collect.main(["--config", str(wrist)])
    assert seen == {k: v for k, v in load_recipe(wrist)["collect"].items() if k != "tasks"}
    assert seen["cameras"] == ["front", "left", "wrist"]
    takeover = load_recipe(CONFIGS / "dmc_takeover.json")["collect"]
    policy = tmp_path / "policy.safetensors"          # the recipe's policy is a training run's, not shipped
    policy.write_bytes(b"")
    collect.main(["--config", str(CONFIGS / "dmc_takeover.json"), "--takeover", str(policy)])
    assert seen.pop("takeover") == (str(policy), *takeover["takeover_steps"], takeover["takeover_near_miss"])
    assert seen == {k: v for k, v in takeover.items()
                    if k not in ("tasks", "takeover", "takeover_steps", "takeover_near_miss")}


@pytest.mark.parametrize("variant", TOY_VARIANTS)
def test_each_toy_checkpoint_was_made_by_its_config(variant, monkeypatch):
    import torch

    import tsmask_lite.course.toy_task as toy

    section = load_recipe(CONFIGS / f"toy_{variant}.json")["toy"]
    _, meta = load_checkpoint(section["out"])
    for key in ("variant", "steps", "batch_size", "lr", "seed"):
        assert meta["training"][key] == section[key], key
    shipped_state, _ = load_checkpoint(section["out"])
    seen = {}
    monkeypatch.setattr(torch, "set_num_threads", lambda n: seen.update(threads=n))   # keep this process's threads
    monkeypatch.setattr(toy, "train_toy_model", lambda model, task, steps, *a, **k: seen.update(model=model) or [0.0])
    monkeypatch.setattr(toy, "save_toy_model", lambda path, model, task, info: seen.update(path=str(path), info=info))
    toy.main(["--config", str(CONFIGS / f"toy_{variant}.json")])
    assert seen["path"] == section["out"] and seen["threads"] == section["threads"]
    assert {k: seen["info"][k] for k in ("variant", "steps", "batch_size", "lr", "seed")} == \
        {k: section[k] for k in ("variant", "steps", "batch_size", "lr", "seed")}
    built = seen["model"].state_dict()
    assert {k: tuple(v.shape) for k, v in built.items()} == {k: tuple(v.shape) for k, v in shipped_state.items()}


@pytest.mark.parametrize("head", ["regression", "autoregressive"])
def test_the_baseline_recipes_are_the_shipped_recipe_with_another_head(head):
    shipped = train_config_from_file(POLICY_RECIPE).flat()
    baseline = train_config_from_file(CONFIGS / f"heads_{head}.json")
    baseline.validate()
    differs = {k for k, v in baseline.flat().items() if shipped[k] != v}
    head_fields = {"head", "out", "aq_summary", "aux_weight", "binary_dims"}
    decoding = {"temperature", "greedy", "execute"}         # each family's own decoding, chosen on validation
    seed = {"seed"}        # the heads table compares seed-0 runs; the shipped TS-Mask policy is the replicates' seed 4
    assert differs <= head_fields | decoding | seed, sorted(differs - head_fields - decoding - seed)
    assert baseline.seed == 0
    assert baseline.model.head == head and (baseline.model.binary_dims == "3") == (head == "regression")
