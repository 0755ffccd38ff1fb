"""Masked-token cross-entropy and the step-unroll loss (paper, Sec. "Training and Inference")."""

import math

import pytest
import torch
import torch.nn.functional as F

from tsmask_lite.losses import combine_losses, masked_token_loss, ts_mask_loss, unroll_backfill_skipped, unroll_inputs

B, T, D, V = 3, 4, 3, 256


def data(seed=0):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(B, T, D, V, generator=g)
    targets = torch.randint(0, V, (B, T, D), generator=g)
    mask = torch.rand(B, T, D, generator=g) < 0.5
    mask[:, 0, 0] = True
    return logits, targets, mask


def test_masked_loss_is_mean_ce_over_masked_positions():
    logits, targets, mask = data()
    expected = F.cross_entropy(logits[mask], targets[mask])
    torch.testing.assert_close(masked_token_loss(logits, targets, mask), expected)


def test_masked_loss_ignores_unmasked_positions():
    logits, targets, mask = data()
    base = masked_token_loss(logits, targets, mask)
    changed = logits.clone()
    changed[~mask] = float("nan")                        # even garbage there changes nothing
    torch.testing.assert_close(masked_token_loss(changed, targets, mask), base)
    other_targets = torch.where(mask, targets, (targets + 7) % V)
    torch.testing.assert_close(masked_token_loss(logits, other_targets, mask), base)


def test_valid_steps_and_errors():
    logits, targets, mask = data()
    valid = torch.ones(B, T, dtype=torch.bool)
    valid[:, -1] = False
    keep = mask & valid[..., None]
    torch.testing.assert_close(masked_token_loss(logits, targets, mask, valid), F.cross_entropy(logits[keep], targets[keep]))
    with pytest.raises(ValueError, match="expected logits"):
        masked_token_loss(logits[..., 0], targets, mask)
    with pytest.raises(TypeError, match="bool"):
        masked_token_loss(logits, targets, mask.float())


def test_unroll_inputs_backfill_the_confident_and_keep_the_rest():
    logits, targets, mask = data()
    tokens, still = unroll_inputs(logits, targets, mask, mask_id=V, num_iters=8, generator=torch.Generator().manual_seed(0))
    assert not (still & ~mask).any(), "only masked positions stay masked"
    assert torch.all(still.sum(dim=(1, 2)) >= 1)
    assert (tokens[still] == V).all()
    assert torch.equal(tokens[~mask], targets[~mask]), "unmasked positions keep the ground truth"
    filled = mask & ~still
    assert torch.equal(tokens[filled], logits.argmax(-1)[filled]), "back-fill with the model's own predictions"
    conf = logits.softmax(-1).max(-1).values
    for b in range(B):
        if filled[b].any():
            assert conf[b][still[b]].max() <= conf[b][filled[b]].min(), "the most confident are filled back"
    # counts follow ceil(gamma(i/I) |M|) for some i in 1..I-1
    allowed = {math.ceil(math.cos(math.pi * i / 16) * n) for n in range(1, T * D + 1) for i in range(1, 8)}
    assert all(c in allowed for c in still.sum(dim=(1, 2)).tolist())


def test_combined_loss_and_gradients():
    torch.testing.assert_close(combine_losses(torch.tensor(2.0), torch.tensor(4.0), 0.5), torch.tensor(8 / 3))
    with pytest.raises(ValueError, match="lambda"):
        combine_losses(torch.tensor(1.0), torch.tensor(1.0), -1)
    _, targets, mask = data()
    table = torch.zeros(T, D, V, requires_grad=True)
    passes = []

    def predict(tokens):
        passes.append(tokens.clone())
        return table[None].expand(tokens.shape[0], -1, -1, -1) + 0.0 * tokens[..., None]
    out = ts_mask_loss(predict, targets, mask, mask_id=V, lam=0.5, generator=torch.Generator().manual_seed(0))
    assert len(passes) == 2 and (passes[0][mask] == V).all()
    torch.testing.assert_close(out["loss"], (out["mask_loss"] + 0.5 * out["unroll_loss"]) / 1.5)
    out["loss"].backward()
    assert table.grad.abs().sum() > 0
    passes.clear()
    plain = ts_mask_loss(predict, targets, mask, mask_id=V, lam=0)
    assert len(passes) == 1 and plain["unroll_loss"] == 0


def test_neighbour_targets_are_normalised_gaussians_peaking_at_the_target():
    from tsmask_lite.losses import neighbour_targets

    soft = neighbour_targets(torch.tensor([[0, 128, 255]]), 256, sigma=1.5)
    assert soft.shape == (1, 3, 256)
    torch.testing.assert_close(soft.sum(-1), torch.ones(1, 3))
    assert soft.argmax(-1).tolist() == [[0, 128, 255]]
    assert soft[0, 1, 129] == soft[0, 1, 127] and soft[0, 1, 130] < soft[0, 1, 129]


def test_neighbour_bin_loss_prefers_near_misses_over_far_ones():
    from tsmask_lite.losses import masked_token_loss

    targets = torch.full((1, 1, 1), 100)
    mask = torch.ones(1, 1, 1, dtype=torch.bool)
    near = torch.full((1, 1, 1, 256), -10.0)
    near[..., 102] = 10
    far = torch.full((1, 1, 1, 256), -10.0)
    far[..., 200] = 10
    plain = [masked_token_loss(x, targets, mask) for x in (near, far)]
    soft = [masked_token_loss(x, targets, mask, bin_sigma=2.0) for x in (near, far)]
    assert plain[0] == pytest.approx(plain[1].item())       # plain cross-entropy: a miss is a miss
    assert soft[0] < soft[1] - 2                            # neighbour targets: a near miss costs less


def test_neighbour_targets_from_the_cached_table_equal_the_gaussian_computed_per_token_bit_for_bit():
    from tsmask_lite.losses import neighbour_targets

    targets = torch.randint(0, 256, (64, 8, 4), generator=torch.Generator().manual_seed(0))
    bins = torch.arange(256, dtype=torch.float32)
    weight = torch.exp(-0.5 * ((bins - targets.unsqueeze(-1).float()) / 1.5) ** 2)
    direct = weight / weight.sum(dim=-1, keepdim=True)      # the formula the table replaced (run once per token)
    with torch.inference_mode():                            # a table built under inference ...
        neighbour_targets(targets, 256, sigma=1.25)
    logits = torch.randn(64, 8, 4, 256, requires_grad=True)
    soft = neighbour_targets(targets, 256, sigma=1.5)
    assert torch.equal(soft, direct)
    (-(soft * logits.log_softmax(-1)).sum()).backward()     # ... and one used in training both work
    soft_inference = neighbour_targets(targets, 256, sigma=1.25)
    (soft_inference * logits).sum().backward()
    assert logits.grad is not None and not soft.requires_grad


def test_unroll_backfills_nothing_for_the_first_iteration_and_single_token_grids():
    share = unroll_backfill_skipped(samples=20_000)
    assert 1 / 7 < share < 0.3          # at least every sample drawn at i = 1 (1 in 7 at I = 8), not most
    assert unroll_backfill_skipped(T=1, D=1, samples=100) == 1.0   # one masked token always stays masked


def test_fill_at_least_one_back_fills_a_token_whenever_two_are_masked():
    generator = torch.Generator().manual_seed(0)
    mask = torch.zeros(3, 8, 4, dtype=torch.bool)
    mask[0, 0, :2] = True                 # |M| = 2: the paper's count keeps both masked at i = 1
    mask[1, 0, 0] = True                  # |M| = 1: that one must stay masked (the loss needs a position)
    mask[2] = True                        # |M| = 32
    logits, targets = torch.randn(3, 8, 4, 16, generator=generator), torch.zeros(3, 8, 4, dtype=torch.long)
    both_kept = 0
    for seed in range(40):
        _, paper = unroll_inputs(logits, targets, mask, 16, 8, torch.Generator().manual_seed(seed))
        _, filled = unroll_inputs(logits, targets, mask, 16, 8, torch.Generator().manual_seed(seed), fill_at_least_one=True)
        both_kept += int(paper[0].sum() == 2)
        assert filled[0].sum() == 1 and filled[1].sum() == 1
        assert 1 <= filled[2].sum() <= 31 and (filled <= mask).all()
    assert both_kept > 0, "some draw of i keeps the whole two-token mask under the paper's count"
    share = unroll_backfill_skipped(samples=20_000, fill_at_least_one=True)
    assert share < 0.08 and unroll_backfill_skipped(samples=20_000) > 0.15
