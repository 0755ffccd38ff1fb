"""Bridge Attention and RoPE (paper, Sec. "Bridge Attention Block")."""

import math

import pytest
import torch

from tsmask_lite.bridge import BridgeAttention, BridgeBlock, RotaryEmbedding

B, M, N_AQ, N_TASK, W, H = 2, 6, 3, 5, 32, 4


def streams(seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, M, W, generator=g), torch.randn(B, N_AQ, W, generator=g),
            torch.randn(B, N_TASK, W, generator=g))


def test_shapes_and_rows_sum_to_one():
    torch.manual_seed(0)
    attn = BridgeAttention(W, H)
    x, aq, task = streams()
    out, alpha = attn(x, aq, task, return_attention=True)
    assert out.shape == (B, M, W)
    assert alpha.shape == (B, H, M, M + N_AQ + N_TASK)
    torch.testing.assert_close(alpha.sum(-1), torch.ones(B, H, M))


def test_gate_is_a_scalar_starting_at_zero_and_task_keys_share_equally():
    torch.manual_seed(0)
    attn = BridgeAttention(W, H)
    assert isinstance(attn.gate, torch.nn.Parameter) and attn.gate.shape == () and attn.gate.item() == 0
    x, aq, task = streams()
    _, alpha = attn(x, aq, task, return_attention=True)
    task_part = alpha[..., M + N_AQ:]
    # tanh(0) = 0: every task logit is 0, so within a row all task keys get the same weight
    torch.testing.assert_close(task_part, task_part[..., :1].expand_as(task_part))
    assert task_part.min() > 0, "logit 0, not -inf: the task stream still gets a share"
    # and the self/AQ part does vary
    assert alpha[..., :M + N_AQ].std() > 1e-3


def test_gate_changes_the_task_share_and_gets_gradients():
    torch.manual_seed(0)
    attn = BridgeAttention(W, H)
    x, aq, task = streams()
    out = attn(x, aq, task)
    out.square().sum().backward()
    assert attn.gate.grad is not None and attn.gate.grad.abs() > 0
    with torch.no_grad():
        attn.gate.fill_(2.0)
    _, alpha = attn(x, aq, task, return_attention=True)
    task_part = alpha[..., M + N_AQ:]
    assert (task_part - task_part[..., :1]).abs().max() > 1e-4, "with g != 0 task keys are told apart"


def test_matches_the_equation_written_out():
    torch.manual_seed(1)
    attn = BridgeAttention(W, H)
    with torch.no_grad():
        attn.gate.fill_(0.7)
    x, aq, task = streams(1)
    out, alpha = attn(x, aq, task, return_attention=True)
    hd = W // H
    split = lambda t: t.view(B, -1, H, hd).transpose(1, 2)  # noqa: E731
    rope = attn.rope
    pos = lambda n: torch.arange(n)  # noqa: E731
    q = rope(split(attn.q_proj(x)), pos(M))
    ks, vs = attn.kv_self(x).chunk(2, -1)
    ka, va = attn.kv_aq(aq).chunk(2, -1)
    kt, vt = attn.kv_task(task).chunk(2, -1)
    ks, ka, kt = rope(split(ks), pos(M)), rope(split(ka), pos(N_AQ)), rope(split(kt), pos(N_TASK))
    logits = torch.cat([q @ ks.transpose(-1, -2), q @ ka.transpose(-1, -2),
                        math.tanh(0.7) * (q @ kt.transpose(-1, -2))], -1) / math.sqrt(hd)
    expected_alpha = logits.softmax(-1)
    z = expected_alpha @ torch.cat([split(vs), split(va), split(vt)], 2)
    expected = attn.out_proj(z.transpose(1, 2).reshape(B, M, W))
    torch.testing.assert_close(alpha, expected_alpha)
    torch.testing.assert_close(out, expected, rtol=1e-4, atol=1e-5)
    # the fast path (scaled_dot_product_attention) gives the same output
    torch.testing.assert_close(attn(x, aq, task), expected, rtol=1e-4, atol=1e-5)


def test_padded_task_keys_get_no_attention():
    torch.manual_seed(0)
    attn = BridgeAttention(W, H)
    x, aq, task = streams()
    pad = torch.zeros(B, N_TASK, dtype=torch.bool)
    pad[:, -2:] = True
    out, alpha = attn(x, aq, task, task_padding=pad, return_attention=True)
    assert torch.all(alpha[..., -2:] == 0)
    torch.testing.assert_close(attn(x, aq, task, task_padding=pad), out, rtol=1e-4, atol=1e-5)
    # changing what sits in the padded slots changes nothing
    task2 = task.clone()
    task2[:, -2:] = 100.0
    torch.testing.assert_close(attn(x, aq, task2, task_padding=pad), out, rtol=1e-4, atol=1e-5)


def test_mask_built_once_per_chunk_equals_the_per_call_mask_and_no_padding_means_no_mask():
    torch.manual_seed(0)
    attn = BridgeAttention(W, H)
    x, aq, task = streams()
    pad = torch.zeros(B, N_TASK, dtype=torch.bool)
    pad[0, -3:] = True
    once = attn.condition_kv(aq, task, pad, num_self=M)
    assert once.attn_mask.shape == (B, 1, 1, M + N_AQ + N_TASK) and not once.attn_mask[0, ..., -3:].any()
    assert once.attn_mask[1].all() and once.attn_mask[:, ..., :M + N_AQ].all()
    per_call = attn.condition_kv(aq, task, pad)
    assert per_call.attn_mask is None and per_call.key_padding is not None
    torch.testing.assert_close(attn(x, condition=once), attn(x, condition=per_call))
    unpadded = attn.condition_kv(aq, task, torch.zeros(B, N_TASK, dtype=torch.bool), num_self=M)
    assert unpadded.key_padding is None and unpadded.attn_mask is None
    torch.testing.assert_close(attn(x, condition=unpadded), attn(x, aq, task))


def test_precomputed_condition_equals_direct():
    torch.manual_seed(0)
    attn = BridgeAttention(W, H, cond_width=24)
    x = torch.randn(B, M, W)
    aq, task = torch.randn(B, N_AQ, 24), torch.randn(B, N_TASK, 24)
    torch.testing.assert_close(attn(x, condition=attn.condition_kv(aq, task)), attn(x, aq, task))


def test_rope_scores_depend_only_on_position_difference():
    rope = RotaryEmbedding(16)
    g = torch.Generator().manual_seed(0)
    q, k = torch.randn(1, 16, generator=g), torch.randn(1, 16, generator=g)
    def score(m, n):
        return (rope(q, torch.tensor([m])) * rope(k, torch.tensor([n]))).sum().item()
    for shift in (1, 5, 37):
        assert score(3, 1) == pytest.approx(score(3 + shift, 1 + shift), abs=1e-4)
        assert score(0, 7) == pytest.approx(score(shift, 7 + shift), abs=1e-4)
    assert abs(score(3, 1) - score(1, 3)) > 1e-3, "direction matters"
    # rotation keeps the norm
    x = torch.randn(4, 16, generator=g)
    torch.testing.assert_close(rope(x, torch.arange(4)).norm(dim=-1), x.norm(dim=-1))


def test_block_and_errors():
    torch.manual_seed(0)
    block = BridgeBlock(W, H)
    x, aq, task = streams()
    cond = block.attn.condition_kv(aq, task)
    y, alpha = block(x, cond, return_attention=True)
    assert y.shape == x.shape and alpha.shape[-1] == M + N_AQ + N_TASK
    with pytest.raises(ValueError, match="divisible"):
        BridgeAttention(30, 4)
    with pytest.raises(ValueError, match="even head dimension"):
        RotaryEmbedding(7)
    with pytest.raises(ValueError, match=r"x must be \(batch, tokens, 32\)"):
        block.attn(torch.randn(B, M, 16), aq, task)
    with pytest.raises(ValueError, match="condition"):
        block.attn(x)
    with pytest.raises(ValueError, match="batch"):
        block.attn(x[:1], condition=cond)


def test_rope_fast_path_equals_the_written_out_rotation_and_caches_it():
    rope = RotaryEmbedding(8)
    x = torch.randn(2, 3, 5, 8)
    torch.testing.assert_close(rope(x), rope(x, torch.arange(5)), atol=1e-6, rtol=1e-5)
    assert rope.rotation(5, torch.float32, x.device) is rope.rotation(5, torch.float32, x.device)
    rope.swap_form = True                                     # the form exported graphs use
    torch.testing.assert_close(rope(x), rope(x, torch.arange(5)), atol=1e-6, rtol=1e-5)
    assert rope.tables(5, torch.float32, x.device) is rope.tables(5, torch.float32, x.device)
    with pytest.raises(ValueError, match="expected x"):
        rope(torch.randn(2, 5, 6))


def test_rotations_cached_during_inference_still_serve_training():
    torch.manual_seed(0)
    attn = BridgeAttention(W, H)
    x, aq, task = streams()
    with torch.inference_mode():
        attn(x, aq, task)                     # fills the RoPE cache inside inference mode
    attn(x.requires_grad_(), aq, task).sum().backward()
    assert x.grad is not None and attn.q_proj.weight.grad is not None
