"""The retrain check: a from-scratch run compared with a shipped checkpoint, weights and header."""

import shutil

import pytest
import torch

from test_policy_and_train import tiny_config
from tsmask_lite.experiments.retrain_check import parse_time_report, retrain_check, seconds_per_step_by_thousand
from tsmask_lite.pipeline.train import train
from tsmask_lite.utils.checkpoint import load_checkpoint, save_checkpoint


def test_two_runs_of_one_config_are_equal_and_a_changed_tensor_is_found(tmp_path):
    for name in ("a", "b"):
        train(tiny_config(tmp_path / name, steps=2, checkpoint_every=2), progress=False)
    same = retrain_check(tmp_path / "a", tmp_path / "b" / "policy.safetensors")
    assert same["weights_equal"] and same["tensors_equal"] == same["tensors_compared"] > 10
    assert same["decoding_equal"] and same["training_config_equal"] and same["steps"] == 2

    tensors, meta = load_checkpoint(tmp_path / "b" / "policy.safetensors")
    name = sorted(tensors)[0]
    tensors[name] = tensors[name] + 0.25
    meta["decoding"]["temperature"] = 2.0
    save_checkpoint(tmp_path / "changed.safetensors", tensors, meta)
    changed = retrain_check(tmp_path / "a", tmp_path / "changed.safetensors")
    assert not changed["weights_equal"] and changed["differing_tensors"] == [name]
    assert changed["max_abs_difference"] == pytest.approx(0.25) and not changed["decoding_equal"]

    shutil.copytree(tmp_path / "a", tmp_path / "c")
    tensors["extra"] = torch.zeros(1)
    save_checkpoint(tmp_path / "extra.safetensors", tensors, meta)
    with pytest.raises(ValueError, match="different tensors"):
        retrain_check(tmp_path / "c", tmp_path / "extra.safetensors")


def test_seconds_per_step_by_thousand_and_the_time_report():
    log = [{"step": s, "elapsed_s": s * (0.3 if s <= 1000 else 0.4)} for s in range(50, 2501, 50)]
    # 0.3 s/step to 1000; then elapsed(2000) = 800, elapsed(2500) = 1000
    assert seconds_per_step_by_thousand(log) == {"1000": 0.3, "2000": 0.5, "2500": 0.4}
    report = "\tElapsed (wall clock) time (h:mm:ss or m:ss): 1:02:03.5\n\tMaximum resident set size (kbytes): 2097152\n"
    assert parse_time_report(report) == {"wall_clock_s": 3723.5, "max_rss_gib": 2.0}
    with pytest.raises(ValueError, match="not a /usr/bin/time"):
        parse_time_report("nothing here")
