"""Lite VLM, instruction tokenizer, action expert and the joined model (paper, Sec. "Method")."""

import pytest
import torch

from helpers import INSTRUCTIONS, tiny_batch, tiny_model
from tsmask_lite.instruction import PAD_ID, UNK_ID, WordTokenizer
from tsmask_lite.vlm import Backbone, BackboneOutput


def test_word_tokenizer():
    words = WordTokenizer.from_texts(INSTRUCTIONS)
    ids, pad = words.encode(["Pick up the RED cube!", "pick up the purple cube"])
    assert ids.shape == (2, words.max_len) and pad.dtype == torch.bool
    assert words.decode(ids)[0] == "pick up the red cube"
    assert ids[1, 3] == UNK_ID and (ids[pad] == PAD_ID).all() and not pad[:, :5].any()
    assert WordTokenizer.from_dict(words.to_dict()).vocabulary == words.vocabulary
    assert WordTokenizer.from_texts(reversed(INSTRUCTIONS)).vocabulary == words.vocabulary
    with pytest.raises(ValueError, match="at most"):
        words.encode(["pick " * (words.max_len + 1)])
    with pytest.raises(TypeError, match="list of instructions"):
        words.encode("pick up the red cube")


def test_vlm_returns_every_layer_and_token_roles():
    model, words = tiny_model(layers=3)
    out = model.backbone(tiny_batch(words))
    assert isinstance(model.backbone, Backbone) and isinstance(out, BackboneOutput)
    assert out.num_layers == 3 and all(h.shape == (3, model.backbone.num_tokens, 32) for h in out.hidden_states)
    cfg = model.backbone.config
    n_image = 2 * cfg.image_grid ** 2
    assert out.task_index.tolist() == list(range(n_image + cfg.max_words))
    assert len(out.aq_index) == cfg.num_action_queries + 1          # AQ tokens plus the proprio token
    assert set(out.task_index.tolist()).isdisjoint(out.aq_index.tolist())
    assert out.padding[:, n_image:n_image + cfg.max_words].any() and not out.padding[:, out.aq_index].any()
    # layers differ from each other (each is a real transformer layer's output)
    assert not torch.allclose(out.hidden_states[0], out.hidden_states[1])


@pytest.mark.parametrize("separate", [False, True])
def test_each_cameras_tokens_are_its_encoders_output(separate):
    """Shared: one call on all cameras equals one call per camera. Separate: camera k's tokens come
    from encoder k, and the encoders are distinct weights that each get a gradient."""
    model, words = tiny_model(layers=3, separate_encoders=separate)
    vlm = model.backbone.eval()
    batch = tiny_batch(words)
    seen = []
    hook = vlm.layers[0].register_forward_pre_hook(lambda module, args: seen.append(args[0]))
    with torch.no_grad():
        vlm(batch)
        hook.remove()
        sentence = vlm.instruction_vector(batch["instruction_ids"], batch["instruction_padding"])
        n = vlm.config.image_grid ** 2
        for k, name in enumerate(vlm.config.cameras):
            image = batch[name].float() / 255 if batch[name].dtype == torch.uint8 else batch[name]
            encoder = vlm.camera_encoders[k] if separate else vlm.image_encoder
            expected = (encoder(image, sentence) + vlm.camera_embedding[k]
                        + vlm.position_embedding[k * n:(k + 1) * n] + sentence[:, None])
            torch.testing.assert_close(seen[0][:, k * n:(k + 1) * n], expected, rtol=1e-5, atol=1e-5)
    if separate:
        assert vlm.image_encoder is None and len(vlm.camera_encoders) == len(vlm.config.cameras) == 2
        shared, _ = tiny_model(layers=3)
        encoder_size = sum(p.numel() for p in shared.backbone.image_encoder.parameters())
        count = sum(p.numel() for p in model.parameters())
        assert count == sum(p.numel() for p in shared.parameters()) + encoder_size
        vlm.train()
        vlm(batch).hidden_states[-1].sum().backward()
        assert all(e.conv_stack[0].weight.grad.abs().sum() > 0 for e in vlm.camera_encoders)
        first, second = (e.conv_stack[0].weight for e in vlm.camera_encoders)
        assert first.data_ptr() != second.data_ptr()


def test_instruction_changes_the_vision_tokens_only_with_film():
    for film, expect_change in ((True, True), (False, False)):
        model, words = tiny_model(film=film)
        for f in model.backbone.image_encoder.films:      # FiLM starts at the identity; give it weights
            torch.nn.init.normal_(f.proj.weight, std=0.5)
        batch = tiny_batch(words, batch=2)
        ids, pad = words.encode([INSTRUCTIONS[0], INSTRUCTIONS[1]])
        batch["front"][1], batch["wrist"][1] = batch["front"][0], batch["wrist"][0]
        tokens = model.backbone.image_encoder(batch["front"].float(), model.backbone.word_embedding(ids).mean(1))
        assert (not torch.allclose(tokens[0], tokens[1])) == expect_change


def test_vlm_errors():
    model, words = tiny_model()
    batch = tiny_batch(words)
    with pytest.raises(KeyError, match="wrist"):
        model.backbone({k: v for k, v in batch.items() if k != "wrist"})
    bad = dict(batch, front=torch.rand(3, 3, 16, 16))
    with pytest.raises(ValueError, match=r"camera 'front': expected images \(batch, 3, 32, 32\)"):
        model.backbone(bad)
    with pytest.raises(ValueError, match="proprio contains NaN"):
        model.backbone(dict(batch, proprio=torch.full((3, 5), float("nan"))))


def test_expert_logits_and_layer_alignment():
    model, words = tiny_model(layers=2)
    out = model.backbone(tiny_batch(words))
    tokens = torch.full((3, 4, 3), model.mask_id)
    logits = model.expert(tokens, model.expert.condition(out))
    assert logits.shape == (3, 4, 3, 256)
    # layer-aligned: perturbing VLM layer 1 changes the output; with last-layer conditioning it does not
    perturbed = BackboneOutput([out.hidden_states[0] + torch.randn_like(out.hidden_states[0]), out.hidden_states[1]], out.task_index, out.aq_index, out.padding)
    assert not torch.allclose(model.expert(tokens, model.expert.condition(perturbed)), logits)
    last, _ = tiny_model(layers=2, layer_aligned=False)
    base = last.expert(tokens, last.expert.condition(out))
    torch.testing.assert_close(last.expert(tokens, last.expert.condition(perturbed)), base)


def test_expert_errors():
    model, words = tiny_model(layers=2)
    cond = model.expert.condition(model.backbone(tiny_batch(words)))
    with pytest.raises(ValueError, match=r"tokens must be \(batch, 4, 3\)"):
        model.expert(torch.zeros(3, 4, 4, dtype=torch.long), cond)
    with pytest.raises(ValueError, match=r"\[0, 256\]"):
        model.expert(torch.full((3, 4, 3), 257), cond)
    with pytest.raises(TypeError, match="int64"):
        model.expert(torch.zeros(3, 4, 3), cond)
    three, _ = tiny_model(layers=3)
    with pytest.raises(ValueError, match="2 blocks but the backbone returned 3 layers"):
        model.expert.condition(three.backbone(tiny_batch(words)))


def test_cached_and_uncached_decoding_agree():
    model, words = tiny_model()
    model.eval()
    batch = tiny_batch(words)
    with torch.no_grad():
        cached = model.decode(batch, num_iters=5, cached=True, generator=torch.Generator().manual_seed(3))
        naive = model.decode(batch, num_iters=5, cached=False, generator=torch.Generator().manual_seed(3))
        other = model.decode(batch, num_iters=5, cached=True, generator=torch.Generator().manual_seed(4))
    assert cached.shape == (3, 4, 3) and cached.max() < 256
    assert torch.equal(cached, naive)
    assert not torch.equal(cached, other)


def test_backbone_runs_once_per_chunk_when_cached():
    model, words = tiny_model()
    calls = []
    model.backbone.register_forward_hook(lambda *a: calls.append(1))
    with torch.no_grad():
        model.decode(tiny_batch(words), num_iters=6, cached=True)
        assert len(calls) == 1
        model.decode(tiny_batch(words), num_iters=6, cached=False)
    # every iteration recomputes the backbone, except the second: the first keeps nothing of 12 tokens
    # (remask_counts(12, 6)[0] == 12), so the grid is unchanged and its logits are reused
    assert len(calls) == 1 + 5


def test_loss_trains_everything_including_the_gate():
    model, words = tiny_model()
    batch = tiny_batch(words)
    targets = torch.randint(0, 256, (3, 4, 3))
    losses = model.loss(batch, targets, generator=torch.Generator().manual_seed(0))
    losses["loss"].backward()
    assert losses["mask"].shape == (3, 4, 3) and losses["mask"].any()
    assert all(b.attn.gate.grad is not None and b.attn.gate.grad.abs() > 0 for b in model.expert.blocks)
    assert model.backbone.action_queries.grad.abs().sum() > 0
    assert model.backbone.image_encoder.conv_stack[0].weight.grad.abs().sum() > 0
    counts = model.parameter_counts(detail=True)
    assert counts["total"] == counts["backbone"] + counts["expert"] > 0
    for part in ("backbone", "expert"):
        assert sum(v for k, v in counts.items() if k.startswith(part + ".")) == counts[part]


def test_model_rejects_mismatched_parts():
    a, _ = tiny_model(layers=2)
    b, _ = tiny_model(layers=3)
    from tsmask_lite.model import TSMaskModel
    with pytest.raises(ValueError, match="one block per layer"):
        TSMaskModel(a.backbone, b.expert)



def test_spatial_softmax_finds_where_a_channel_fires():
    from tsmask_lite.vlm import TwinImageEncoder

    x = torch.zeros(1, 2, 5, 5)
    x[0, 0, 4, 0] = 50.0        # channel 0 fires at the bottom-left corner
    x[0, 1, 2, 2] = 50.0        # channel 1 at the centre
    points = TwinImageEncoder.spatial_softmax(x)        # (B, 2C): x of every channel, then y
    torch.testing.assert_close(points, torch.tensor([[-1.0, 0.0, 1.0, 0.0]]), atol=1e-4, rtol=0)


def test_keypoints_switch_keeps_the_token_shapes():
    from tsmask_lite.vlm import LiteVLM, VLMConfig

    _, words = tiny_model()
    batch = tiny_batch(words)
    for keypoints in (False, True):
        vlm = LiteVLM(VLMConfig(vocab_size=words.size, max_words=words.max_len, image_size=32, channels=8, width=32,
                                num_layers=1, num_heads=4, proprio_dim=5, keypoints=keypoints))
        out = vlm(batch)
        assert out.hidden_states[0].shape == (3, vlm.num_tokens, 32)


def test_cell_tokens_hold_their_cells_feature_map_and_average_pooling_loses_the_position():
    from tsmask_lite.vlm import TwinImageEncoder, VLMConfig

    x = torch.arange(2 * 3 * 8 * 8, dtype=torch.float32).view(2, 3, 8, 8)
    cells = TwinImageEncoder(VLMConfig(vocab_size=4, channels=3, image_grid=2))._cells(x)
    assert cells.shape == (2, 4, 3 * 4 * 4)
    # token 1 is the top-right cell (row-major): rows 0-3, columns 4-7, every channel
    torch.testing.assert_close(cells[:, 1], x[:, :, :4, 4:].flatten(1))
    moved = torch.zeros(1, 1, 8, 8)
    moved[0, 0, 0, 0] = 1.0
    other = torch.zeros(1, 1, 8, 8)
    other[0, 0, 3, 3] = 1.0                     # same cell, another position
    average = TwinImageEncoder(VLMConfig(vocab_size=4, channels=1, image_grid=2, pooling="average"))
    cell = TwinImageEncoder(VLMConfig(vocab_size=4, channels=1, image_grid=2))
    assert torch.equal(average._cells(moved), average._cells(other))
    assert not torch.equal(cell._cells(moved), cell._cells(other))


def test_image_grid_and_pooling_are_checked():
    from tsmask_lite.vlm import TwinImageEncoder, VLMConfig

    with pytest.raises(ValueError, match="multiple of image_grid"):
        TwinImageEncoder(VLMConfig(vocab_size=4, image_size=64, image_grid=3))
    with pytest.raises(ValueError, match="pooling"):
        TwinImageEncoder(VLMConfig(vocab_size=4, pooling="max"))


def test_proprioception_is_standardised_with_the_configured_statistics():
    from tsmask_lite.vlm import ProprioEncoder, VLMConfig

    config = VLMConfig(vocab_size=4, width=8, proprio_dim=2, proprio_mean=(0.1, -2.0), proprio_std=(0.05, 4.0))
    encoder = ProprioEncoder(config)
    raw = torch.tensor([[0.15, 2.0]])                        # one standard deviation above the mean in both
    expected = encoder.weight.sum(1) + encoder.bias
    torch.testing.assert_close(encoder(raw)[0, 0], expected)
    assert "mean" not in encoder.state_dict()                # statistics travel in the config, not the weights
    assert VLMConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="proprio_std"):
        ProprioEncoder(VLMConfig(vocab_size=4, proprio_dim=2, proprio_std=(1.0, 0.0)))
    with pytest.raises(ValueError, match="proprio_mean has 1 values"):
        ProprioEncoder(VLMConfig(vocab_size=4, proprio_dim=2, proprio_mean=(1.0,)))
    with pytest.raises(ValueError, match="NaN"):
        encoder(torch.tensor([[float("nan"), 0.0]]))


def test_aq_readout_adds_a_position_specific_read_out_of_the_vision_tokens_to_the_queries():
    from tsmask_lite.vlm import LiteVLM, VLMConfig

    _, words = tiny_model()
    batch = tiny_batch(words)
    config = dict(vocab_size=words.size, max_words=words.max_len, image_size=32, channels=8, width=32, num_layers=1,
                  num_heads=4, proprio_dim=5)
    plain, readout = LiteVLM(VLMConfig(**config)), LiteVLM(VLMConfig(**config, aq_readout=True))
    assert plain.aq_readout is None and plain.num_tokens == readout.num_tokens
    n_image = 2 * readout.config.image_grid ** 2
    assert readout.aq_readout.in_features == n_image * 32
    out = readout(batch)
    out.hidden_states[0][:, readout.aq_index].sum().backward()
    assert readout.aq_readout.weight.grad.abs().sum() > 0


def _model_with(**expert_switches):
    from tsmask_lite.action_expert import ActionExpert, ExpertConfig
    from tsmask_lite.model import TSMaskModel

    model, words = tiny_model()
    expert = ActionExpert(ExpertConfig(T=4, D=3, width=32, num_heads=4, num_layers=2, cond_width=32,
                                       num_aq=3, **expert_switches))          # 2 Action Queries + proprio
    return TSMaskModel(model.backbone, expert), words


def test_aq_summary_reaches_every_action_token_and_checks_the_stream_length():
    from tsmask_lite.action_expert import ActionExpert, ExpertConfig

    model, words = _model_with(aq_summary=True)
    out = model.backbone(tiny_batch(words))
    condition = model.expert.condition(out)
    assert condition[0].aq_summary.shape == (3, 32) and all(c.aq_summary is None for c in condition[1:])
    tokens = torch.full((3, 4, 3), model.mask_id)
    base = model.expert(tokens, condition)
    shifted = [condition[0].__class__(**{**vars(condition[0]), "aq_summary": condition[0].aq_summary + 1}),
               *condition[1:]]
    assert not torch.allclose(model.expert(tokens, shifted), base)
    with pytest.raises(ValueError, match="num_aq"):
        ActionExpert(ExpertConfig(T=4, D=3, width=32, num_heads=4, num_layers=2, cond_width=32, aq_summary=True))
    wrong, _ = _model_with(aq_summary=True)
    wrong.expert.config.num_aq = 5
    with pytest.raises(ValueError, match="AQ stream has 3 tokens"):
        wrong.expert.condition(out)


def test_auxiliary_regression_adds_an_l1_term_that_trains_the_backbone():
    model, words = _model_with(aux_regression=True)
    batch = tiny_batch(words)
    targets = torch.randint(0, 256, (3, 4, 3))
    actions = torch.rand(3, 4, 3) * 2 - 1
    with pytest.raises(ValueError, match="normalised actions"):
        model.loss(batch, targets, generator=torch.Generator().manual_seed(0))
    losses = model.loss(batch, targets, generator=torch.Generator().manual_seed(0), actions=actions, aux_weight=0.5)
    assert losses["aux_loss"] > 0
    torch.testing.assert_close(losses["loss"], (losses["mask_loss"] + 0.5 * losses["unroll_loss"]) / 1.5
                               + 0.5 * losses["aux_loss"])
    losses["loss"].backward()
    assert model.aux_head[1].weight.grad.abs().sum() > 0
    assert model.backbone.image_encoder.conv_stack[0].weight.grad.abs().sum() > 0
    counts = model.parameter_counts()
    assert counts["total"] == counts["backbone"] + counts["expert"] + counts["aux_head"]


def test_conv_norm_keeps_features_from_collapsing_and_old_configs_load_without_it():
    from tsmask_lite.vlm import TwinImageEncoder, VLMConfig

    normed = TwinImageEncoder(VLMConfig(vocab_size=4, image_size=32, channels=8, width=16))
    plain = TwinImageEncoder(VLMConfig(vocab_size=4, image_size=32, channels=8, width=16, conv_norm=False))
    assert sum(isinstance(m, torch.nn.GroupNorm) for m in normed.modules()) == 5
    assert not any(isinstance(m, torch.nn.GroupNorm) for m in plain.modules())
    # a strongly negative bias puts every pre-activation in GELU's flat region: without the norm the
    # features stop depending on the image; GroupNorm re-centres each sample's map, so they do not
    for encoder in (normed, plain):
        with torch.no_grad():
            for conv in [*encoder.conv_stack, *encoder.patchify]:
                conv.bias.fill_(-20.0)
    images = torch.rand(4, 3, 32, 32)
    cond = torch.zeros(4, 16)
    a, b = [torch.nn.functional.gelu(encoder.norms[0](encoder.conv_stack[0](images))) for encoder in (normed, plain)]
    assert a.std(0).mean() > 0.1 and b.std(0).mean() < 1e-6
    assert normed(images, cond).std(0).mean() > 100 * plain(images, cond).std(0).mean()
    old = VLMConfig(vocab_size=4).to_dict()
    del old["conv_norm"]
    assert VLMConfig.from_dict(old).conv_norm is False and VLMConfig(vocab_size=4).conv_norm is True
