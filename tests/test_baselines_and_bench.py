"""The autoregressive and regression baselines, and the speed benchmark's output."""

import hashlib
import json

import pytest
import torch

from helpers import tiny_batch, tiny_model
from test_policy_and_train import tiny_config
from tsmask_lite.baselines import AutoregressiveHead, RegressionHead
from tsmask_lite.experiments.bench import main
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.pipeline.train import train


def backbone_and_heads():
    model, words = tiny_model(T=3, D=2)
    out = model.backbone(tiny_batch(words))
    torch.manual_seed(0)
    return out, AutoregressiveHead(3, 2, width=32, num_layers=2, num_heads=4, num_bins=16).eval(), RegressionHead(3, 2, 32)


def test_autoregressive_logits_are_causal():
    out, ar, _ = backbone_and_heads()
    tokens = torch.randint(0, 16, (3, 3, 2))
    changed = tokens.clone()
    changed[:, 1, 1] = (changed[:, 1, 1] + 5) % 16            # flat position 3
    a, b = ar.logits(out, tokens).flatten(1, 2), ar.logits(out, changed).flatten(1, 2)
    torch.testing.assert_close(a[:, :4], b[:, :4])             # positions <= 3 never see token 3
    assert not torch.allclose(a[:, 4:], b[:, 4:])


def test_cached_autoregressive_decoding_equals_recomputing_the_sequence():
    out, ar, _ = backbone_and_heads()
    cached = ar.decode(out)
    tokens = torch.zeros(3, 3, 2, dtype=torch.long)
    with torch.no_grad():
        for n in range(6):                                    # greedy, recomputing everything each step
            tokens.view(3, 6)[:, n] = ar.logits(out, tokens).flatten(1, 2)[:, n].argmax(-1)
    assert torch.equal(cached, tokens)


def test_cached_cross_attention_equals_multihead_attention_with_padding():
    out, ar, _ = backbone_and_heads()
    assert out.padding.any()                                   # the instruction is padded: the mask matters
    layer = ar.layers[0].eval()
    h = torch.randn(3, 2, 32)
    with torch.no_grad():
        reference = layer.cross(h, out.hidden_states[-1], out.hidden_states[-1], key_padding_mask=out.padding,
                                need_weights=False)[0]
        cache = {}
        torch.testing.assert_close(layer._cached_cross(h, out.hidden_states[-1], out.padding, cache), reference)
        assert cache["memory_k"].shape == (3, 4, out.hidden_states[-1].shape[1], 8)
        torch.testing.assert_close(layer._cached_cross(h, out.hidden_states[-1] * 0, out.padding, cache), reference)


def test_autoregressive_sampling_follows_the_temperature():
    out, ar, _ = backbone_and_heads()
    cold = ar.decode(out, greedy=False, generator=torch.Generator().manual_seed(0), temperature=1e-4)
    assert torch.equal(cold, ar.decode(out))                     # near zero temperature: the greedy tokens
    hot = [ar.decode(out, greedy=False, generator=torch.Generator().manual_seed(s), temperature=100.0) for s in range(3)]
    assert not all(torch.equal(hot[0], h) for h in hot[1:])       # a flat distribution: the draws differ
    with pytest.raises(ValueError, match="temperature"):
        ar.decode(out, greedy=False, temperature=0.0)


def test_regression_head_range_and_masked_l1():
    out, _, regression = backbone_and_heads()
    actions = regression(out)
    assert actions.shape == (3, 3, 2) and actions.abs().max() <= 1
    target = actions.detach().clone()
    target[:, 2] += 0.5                                       # error only on the last step...
    valid = torch.tensor([[True, True, False]] * 3)            # ...which is padding
    assert regression.loss(out, target, valid).item() == 0
    assert regression.loss(out, target).item() > 0


def test_a_binary_dimension_is_executed_by_its_sign_and_trained_by_cross_entropy():
    out, _, _ = backbone_and_heads()
    torch.manual_seed(0)
    head = RegressionHead(3, 2, 32, binary_dims=(1,))
    actions = head(out)
    raw = head.outputs(out)
    assert set(actions[..., 1].unique().tolist()) <= {-1.0, 1.0}
    assert torch.equal(actions[..., 1] > 0, raw[..., 1] > 0)
    torch.testing.assert_close(actions[..., 0], torch.tanh(raw[..., 0]))
    target = actions.detach().clone()
    target[..., 1] = torch.where(raw[..., 1] > 0, 0.7, -0.7).detach()      # the same on/off commands
    agree = head.loss(out, target).item()
    target[..., 1] = -target[..., 1]                                            # every command the other way
    assert head.loss(out, target).item() > agree
    expected = torch.nn.functional.binary_cross_entropy_with_logits(raw[..., 1], (target[..., 1] > 0).float())
    torch.testing.assert_close(head.loss(out, target), expected)             # no L1 error left: the BCE alone
    with pytest.raises(ValueError, match="binary_dims"):
        RegressionHead(3, 2, 32, binary_dims=(2,))


def test_binary_dims_train_a_regression_baseline_only(tmp_path):
    from tsmask_lite.pipeline.config import parse_dims

    assert parse_dims("3") == (3,) and parse_dims("") == () and parse_dims("1, 3") == (1, 3)
    with pytest.raises(ValueError, match="comma-separated"):
        parse_dims("suction")
    with pytest.raises(ValueError, match="regression head"):
        tiny_config(tmp_path, steps=1).override(binary_dims="1").validate()
    config = tiny_config(tmp_path / "run", steps=1, checkpoint_every=1).override(
        head="regression", binary_dims="3", aux_weight=0.0, aq_summary=False)       # the sample's suction
    policy = train(config, progress=False)
    assert policy.model.config.binary_dims == (3,)
    reloaded, _ = TSMaskPolicy.load(tmp_path / "run" / "policy.safetensors")
    assert reloaded.model.config.binary_dims == (3,)


def test_bench_command_writes_the_headline_keys(tmp_path):
    out = tmp_path / "run"
    train(tiny_config(out, steps=1, checkpoint_every=1), progress=False)
    path = tmp_path / "bench.json"
    main(["--checkpoint", str(out / "policy.safetensors"), "--repeats", "2", "--json", str(path)])
    result = json.loads(path.read_text())
    for key in ("remask_ms", "naive_remask_ms", "ar_ms", "regression_ms", "realtime_factor", "host_reference_ms"):
        assert result[key] > 0, key
    assert result["host_reference_ms"] == result["1_thread"]["host_reference_ms"]      # timed in the same rounds
    assert result["control_timestep_s"] == 0.05                                   # LIBERO-mini's 20 Hz
    assert result["realtime_factor"] == result["remask_ms"] / 1000 / (result["execute"] * 0.05)
    assert set(result["remask_ms_by_iters"]) == {"1", "2", "4", "8", "16"}
    assert result["checkpoint_sha256"] == hashlib.sha256((out / "policy.safetensors").read_bytes()).hexdigest()


def test_bench_default_checkpoint_is_the_shipped_policy():
    from tsmask_lite.experiments.bench import SHIPPED

    assert SHIPPED.is_file() and SHIPPED.parts[-4:] == ("data", "checkpoints", "policy", "tsmask_policy.safetensors")


def test_bench_control_rate_is_the_environments():
    from tsmask_lite.envs import DMC, LIBERO_MINI, make

    assert make("object/red_cube_in_bin").control_timestep() == LIBERO_MINI.control_timestep
    assert make("dmc/reach_site").control_timestep() == DMC.control_timestep
