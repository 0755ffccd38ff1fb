"""ReMask decoding (paper, Sec. "Training and Inference")."""

import math

import pytest
import torch

from tsmask_lite.decoding import (
    draw_uniform,
    gumbel_noise,
    remask_counts,
    remask_decode,
    remask_gamma,
    remask_passes,
)
from tsmask_lite.masking import lowest_k

T, D, V = 4, 3, 256


def random_predict(seed=0):
    g = torch.Generator().manual_seed(seed)
    table = torch.randn(T, D, V, generator=g) * 3
    calls = []

    def predict(tokens, mask):
        calls.append((tokens.clone(), mask.clone()))
        # logits that also depend on the kept tokens, so iterations interact
        context = (tokens != V).float().sum(dim=(1, 2), keepdim=True)[..., None]
        return table[None].expand(tokens.shape[0], -1, -1, -1) + 0.1 * context
    return predict, calls


def test_gamma_and_the_papers_count_rule():
    assert remask_gamma(0) == 1 and remask_gamma(1) == 0 and remask_gamma(0.5) == pytest.approx(math.sqrt(0.5))
    counts = remask_counts(56, 8)
    expected, masked = [], 56
    for i in range(1, 9):
        masked = math.ceil(math.cos(math.pi * i / 16) * masked) if i < 8 else 0
        expected.append(masked)
    assert counts == expected == [55, 51, 43, 31, 18, 7, 2, 0]
    maskgit = remask_counts(56, 8, rule="maskgit")
    assert maskgit == [54, 51, 46, 39, 31, 21, 10, 0]  # floor(gamma(i/I) * 56)
    with pytest.raises(ValueError, match="unknown re-masking rule"):
        remask_counts(56, 8, rule="linear")


@pytest.mark.parametrize("rule", ["remask", "maskgit"])
@pytest.mark.parametrize("greedy", [True, False])
def test_decoding_invariants(rule, greedy):
    predict, calls = random_predict()
    tokens, history = remask_decode(predict, 5, T, D, num_iters=6, mask_id=V, rule=rule, greedy=greedy,
                                    generator=torch.Generator().manual_seed(0), return_history=True)
    assert tokens.shape == (5, T, D) and tokens.dtype == torch.long
    assert (tokens < V).all(), "no [MASK] left"
    counts = remask_counts(T * D, 6, rule)
    changed = [after < before for before, after in zip([T * D, *counts], counts)]     # this iteration kept something
    assert len(history) == 6 and len(calls) == 1 + sum(changed[:-1]), "a grid left unchanged is not predicted again"
    assert len(calls) == remask_passes(T * D, 6, rule)
    assert all(not torch.equal(a[0], b[0]) for a, b in zip(calls, calls[1:]))
    previous_mask = torch.ones(5, T, D, dtype=torch.bool)
    previous_tokens = torch.full((5, T, D), V)
    for step, count in zip(history, counts):
        assert torch.equal(step.filled, previous_mask), "every masked position is predicted"
        assert torch.all(step.mask.sum(dim=(1, 2)) == count), "the count rule"
        assert not (step.mask & ~previous_mask).any(), "a kept token is never masked again"
        kept_before = ~previous_mask
        assert torch.equal(step.tokens[kept_before], previous_tokens[kept_before]), "kept tokens never change"
        # the re-masked ones are the lowest-confidence of those filled
        newly_kept = step.filled & ~step.mask
        for b in range(5):
            if step.mask[b].any() and newly_kept[b].any():
                assert step.confidence[b][step.mask[b]].max() <= step.confidence[b][newly_kept[b]].min()
        assert (step.tokens[step.mask] == V).all()
        assert torch.equal(step.argmax, predict(torch.where(step.filled, V, step.tokens), step.filled).argmax(-1))
        previous_mask, previous_tokens = step.mask, step.tokens
    assert torch.equal(history[-1].tokens, tokens)


def test_an_iteration_that_keeps_nothing_reuses_the_logits_with_the_same_result():
    # the paper's count on 12 tokens at I = 6: ceil(cos(pi/12) * 12) = 12, so iteration 1 keeps nothing
    assert remask_counts(T * D, 6)[0] == T * D
    assert remask_passes(32, 8) == 7 and remask_passes(32, 1) == 1 and remask_passes(56, 8) == 8
    predict, calls = random_predict()
    reused = remask_decode(predict, 3, T, D, 6, mask_id=V, generator=torch.Generator().manual_seed(4))
    assert len(calls) == 5 and torch.equal(calls[0][0], calls[0][0].new_full((3, T, D), V))
    # the same sampled tokens as a decoder that calls predict at every iteration (a copy of the loop without reuse)
    from tsmask_lite.decoding import _choose
    g, tokens, mask = torch.Generator().manual_seed(4), torch.full((3, T, D), V), torch.ones(3, T, D, dtype=torch.bool)
    for still_masked in remask_counts(T * D, 6):
        choice, confidence = _choose(predict(tokens, mask), 1.0, False, g)
        tokens = torch.where(mask, choice, tokens)
        ranked = torch.where(mask, confidence, torch.full_like(confidence, float("inf"))).flatten(1)
        order = ranked.argsort(dim=1, stable=True).argsort(dim=1, stable=True)
        mask = (order < still_masked).view(3, T, D) & mask
        tokens = torch.where(mask, V, tokens)
    assert torch.equal(tokens, reused)


def test_greedy_is_argmax_and_sampling_is_seeded():
    predict, _ = random_predict()
    greedy = remask_decode(predict, 2, T, D, num_iters=1, mask_id=V, greedy=True)
    logits = predict(torch.full((2, T, D), V), torch.ones(2, T, D, dtype=torch.bool))
    assert torch.equal(greedy, logits.argmax(-1))
    a = remask_decode(predict, 2, T, D, 4, mask_id=V, generator=torch.Generator().manual_seed(1))
    b = remask_decode(predict, 2, T, D, 4, mask_id=V, generator=torch.Generator().manual_seed(1))
    c = remask_decode(predict, 2, T, D, 4, mask_id=V, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_low_temperature_approaches_greedy():
    predict, _ = random_predict()
    greedy = remask_decode(predict, 8, T, D, 4, mask_id=V, greedy=True)
    cold = remask_decode(predict, 8, T, D, 4, mask_id=V, temperature=1e-3, generator=torch.Generator().manual_seed(0))
    assert torch.equal(greedy, cold)


def test_errors():
    predict, _ = random_predict()
    with pytest.raises(ValueError, match="temperature"):
        remask_decode(predict, 1, T, D, 4, mask_id=V, temperature=0)
    with pytest.raises(ValueError, match=r"logits \(batch, T, D, V\)"):
        remask_decode(lambda t, m: torch.zeros(1, T, V), 1, T, D, 4, mask_id=V)
    with pytest.raises(ValueError, match="NaN or inf"):
        remask_decode(lambda t, m: torch.full((1, T, D, V), float("nan")), 1, T, D, 4, mask_id=V)
    with pytest.raises(ValueError, match="reserved for \\[MASK\\]"):
        remask_decode(lambda t, m: torch.zeros(1, T, D, V + 1), 1, T, D, 4, mask_id=V)


def test_the_comparison_ranking_is_a_stable_sorts():
    """ReMask ranks by pairwise comparison (an exported graph cannot sort stably): the same sets as
    a stable double argsort, ties and kept (inf) entries included."""
    g = torch.Generator().manual_seed(0)
    for _ in range(300):
        scores = torch.randint(0, 5, (3, 32), generator=g).float()
        scores[scores == 4] = float("inf")
        k = int(torch.randint(0, 33, (1,), generator=g))
        ranks = scores.argsort(dim=-1, stable=True).argsort(dim=-1, stable=True)
        assert torch.equal(lowest_k(scores, k), ranks < k)


def test_gumbel_noise_made_beforehand_gives_the_generators_tokens():
    predict, _ = random_predict()
    g = torch.Generator().manual_seed(5)
    gumbel = gumbel_noise(torch.stack([draw_uniform((2, T, D, V), g) for _ in range(6)]))
    a = remask_decode(predict, 2, T, D, 6, mask_id=V, temperature=2.0, generator=torch.Generator().manual_seed(5))
    b = remask_decode(predict, 2, T, D, 6, mask_id=V, temperature=2.0, gumbel=gumbel)
    assert torch.equal(a, b)
    assert not torch.equal(a, remask_decode(predict, 2, T, D, 6, mask_id=V, temperature=2.0, gumbel=gumbel.flip(0)))
