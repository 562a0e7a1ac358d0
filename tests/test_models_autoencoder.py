"""The autoencoder network and its loss: shapes, masks, and that every shortcut (the fused
embedding table, the packed encoder, the shared first decoder attention, the masked parameter
head) computes what the textbook form does. Batches are real models of ../shared/data."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from deepcad_lit.cad import CADError, load_json, macro
from deepcad_lit.data.dataset import pad_encoded
from deepcad_lit.data.variants import get_representation
from deepcad_lit.models import CADLoss, CADTransformer, valid_rows

SMALL = dict(d_model=32, n_heads=4, n_layers_enc=2, n_layers_dec=2, dim_ff=64, d_z=32,
             arg_embed_dim=8)


@pytest.fixture(scope="module")
def real_vectors(deepcad_json_dir) -> list[np.ndarray]:
    """24 real release vectors (unpadded), of different lengths."""
    vecs = []
    for path in sorted(deepcad_json_dir.glob("*.json")):
        try:
            vecs.append(load_json(path).to_vector())
        except (CADError, ValueError):
            continue                                 # beyond the dataset's limits
        if len(vecs) == 24:
            break
    assert len({len(v) for v in vecs}) > 5
    return vecs


@pytest.fixture(scope="module")
def batch(real_vectors) -> tuple[torch.Tensor, torch.Tensor]:
    v = torch.from_numpy(np.stack([macro.pad_vector(x) for x in real_vectors]))
    return v[..., 0], v[..., 1:]


def small_net(seed: int = 0, **kwargs) -> CADTransformer:
    torch.manual_seed(seed)
    return CADTransformer(**{**SMALL, **kwargs})


def test_paper_configuration_sizes():
    net = CADTransformer()
    assert (net.n_args, net.max_len, net.n_arg_classes) == (16, 60, 257)
    assert len(net.encoder) == len(net.decoder) == 4
    assert net.embedding.arg.weight.shape == (257, 256)                 # W_b
    assert net.embedding.arg_proj.weight.shape == (256, 16 * 256)       # W_a
    assert net.args_head.out_features == 16 * 257
    assert net.command_head.out_features == macro.N_COMMANDS
    n = sum(p.numel() for p in net.parameters())
    assert 6e6 < n < 7.5e6                    # the release (64-wide W_b) has 5.92M


def test_valid_rows_are_the_rows_through_the_first_eos(real_vectors, batch):
    command, _ = batch
    rows = valid_rows(command)
    assert rows.sum(dim=1).tolist() == [len(v) for v in real_vectors]
    first_eos = (command == macro.EOS_IDX).int().argmax(dim=1)
    assert (command[torch.arange(len(command)), first_eos] == macro.EOS_IDX).all()
    assert rows[torch.arange(len(command)), first_eos].all()


def test_shapes_and_latent_range(batch):
    command, args = batch
    net = small_net().eval()
    z = net.encode(command, args)
    assert z.shape == (len(command), SMALL["d_z"])
    assert z.abs().max() < 1                                            # tanh
    cmd_logits, args_logits = net.decode(z)
    assert cmd_logits.shape == (len(command), 60, macro.N_COMMANDS)
    assert args_logits.shape == (len(command), 60, 16, 257)


def test_latent_ignores_padding_and_the_rest_of_the_batch(batch):
    """The packed encoder: z of a model depends on its rows through the first EOS only."""
    command, args = batch
    net = small_net().eval()
    with torch.no_grad():
        z = net.encode(command, args)
        alone = torch.cat([net.encode(command[i:i + 1], args[i:i + 1]) for i in range(4)])
        noisy_cmd, noisy_args = command.clone(), args.clone()
        pad = ~valid_rows(command)
        noisy_cmd[pad] = torch.randint(0, macro.N_COMMANDS, (int(pad.sum()),))
        noisy_args[pad] = torch.randint(-1, 256, (int(pad.sum()), 16))
        z_noisy = net.encode(noisy_cmd, noisy_args)
    torch.testing.assert_close(alone, z[:4], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(z_noisy, z, atol=1e-5, rtol=1e-4)
    # ...and it does depend on the model's own rows
    changed = args.clone()
    changed[0, 1, :2] = (changed[0, 1, :2] + 50) % 256
    with torch.no_grad():
        assert not torch.allclose(net.encode(command, changed)[0], z[0])


def test_decoder_rows_are_per_model(batch):
    """The first decoder block runs its attention once for all models; each model's
    output must still be its own decoding."""
    command, args = batch
    net = small_net().eval()
    with torch.no_grad():
        z = net.encode(command, args)
        together = net.decode_hidden(z[:5])
        alone = torch.cat([net.decode_hidden(z[i:i + 1]) for i in range(5)])
    torch.testing.assert_close(together, alone, atol=1e-5, rtol=1e-4)
    assert not torch.allclose(together[0], together[1])


def test_fused_embedding_table_is_the_textbook_embedding(batch):
    """sum_j T[j, p_j] == W_a flat(W_b delta_p), values and gradients."""
    _, args = batch
    emb_a = small_net().embedding
    emb_b = small_net().embedding
    fused = emb_a.embed_args(args)                                  # B * 60 rows > 257
    direct = emb_b.arg_proj(emb_b.arg(args + 1).flatten(-2))
    torch.testing.assert_close(fused, direct, atol=1e-5, rtol=1e-4)
    weights = torch.randn_like(direct)
    (fused * weights).sum().backward()
    (direct * weights).sum().backward()
    for pa, pb in zip(emb_a.parameters(), emb_b.parameters()):
        if pa.grad is not None or pb.grad is not None:
            torch.testing.assert_close(pa.grad, pb.grad, atol=1e-4, rtol=1e-4)
    # few rows take the direct form: the same numbers
    few = args[:2, :10]
    torch.testing.assert_close(emb_a.embed_args(few), direct[:2, :10], atol=1e-5, rtol=1e-4)


def test_unused_parameter_is_class_zero(batch):
    _, args = batch
    emb = small_net().embedding
    assert (args == -1).any()
    single = emb.embed_args(args[:1, :1])
    by_hand = emb.arg_proj(emb.arg.weight[(args[0, 0] + 1)].flatten())
    torch.testing.assert_close(single[0, 0], by_hand)


def test_masked_head_matches_the_full_head(batch):
    command, args = batch
    net = small_net()
    loss = CADLoss(macro.CMD_ARGS_MASK)
    masks = loss.masks(command)
    hidden = net.decode_hidden(net.encode(command, args))
    full = net.args_logits(hidden)
    sparse = net.args_logits(hidden, masks.args)
    assert sparse.shape == (int(masks.args.sum()), 257)
    torch.testing.assert_close(sparse, full[masks.args])
    g_sparse = torch.autograd.grad(sparse.square().sum(), net.args_head.weight, retain_graph=True)
    g_full = torch.autograd.grad(full[masks.args].square().sum(), net.args_head.weight)
    torch.testing.assert_close(g_sparse[0], g_full[0], atol=1e-4, rtol=1e-4)


def test_loss_is_equation_3_over_the_masked_terms(batch):
    command, args = batch
    torch.manual_seed(1)
    cmd_logits = torch.randn(*command.shape, macro.N_COMMANDS, requires_grad=True)
    args_logits = torch.randn(*args.shape, 257, requires_grad=True)
    loss = CADLoss(macro.CMD_ARGS_MASK, beta=2.0)
    out = loss(cmd_logits, args_logits, command, args)
    # by hand: the rows through the first EOS; the parameters the gt command uses
    rows, used = [], []
    for b in range(len(command)):
        n = int((command[b] != macro.EOS_IDX).long().cumprod(0).sum()) + 1
        rows += [(b, i) for i in range(n)]
        used += [(b, i, j) for i in range(60) for j in range(16)
                 if macro.CMD_ARGS_MASK[int(command[b, i]), j]]
    assert all(args[b, i, j] >= 0 for b, i, j in used)
    ce_cmd = torch.stack([F.cross_entropy(cmd_logits[b, i], command[b, i]) for b, i in rows])
    ce_arg = torch.stack([F.cross_entropy(args_logits[b, i, j], args[b, i, j] + 1)
                          for b, i, j in used])
    torch.testing.assert_close(out["loss_cmd"], ce_cmd.mean())
    torch.testing.assert_close(out["loss_args"], ce_arg.mean())
    torch.testing.assert_close(out["loss"], ce_cmd.mean() + 2.0 * ce_arg.mean())
    # what is not scored has no gradient
    out["loss"].backward()
    assert cmd_logits.grad[~valid_rows(command)].abs().max() == 0
    unused = ~torch.as_tensor(macro.CMD_ARGS_MASK)[command]
    assert args_logits.grad[unused].abs().max() == 0
    assert args_logits.grad[~unused].abs().max() > 0


def test_ordinal_targets_score_a_near_level_better_than_a_far_one(batch):
    command, args = batch
    masks = CADLoss(macro.CMD_ARGS_MASK).masks(command)
    target = args[masks.args]
    param = torch.arange(16).expand_as(masks.args)[masks.args]
    discrete = torch.as_tensor(macro.DISCRETE_MASK)[param]
    cmd_logits = F.one_hot(command, macro.N_COMMANDS).float() * 20

    def hard_at(levels):                           # all the mass on the given levels
        return F.one_hot(levels + 1, 257).float() * 20

    def soft_at(levels):                           # a bump 3 levels wide around them
        k = torch.arange(257).float()
        return -0.5 * ((k - (levels + 1).unsqueeze(-1).float()) / 3.0) ** 2

    one_hot = CADLoss(macro.CMD_ARGS_MASK, discrete_args=macro.DISCRETE_ARGS)
    ordinal = CADLoss(macro.CMD_ARGS_MASK, discrete_args=macro.DISCRETE_ARGS, ordinal_sigma=2.0)
    cont = ~discrete & (target >= 4) & (target <= 190)
    assert cont.sum() > 10
    near = torch.where(cont, target + 1, target)   # one level off (continuous ones only)
    far = torch.where(cont, target + 60, target)

    def loss(fn, logits):
        return fn(cmd_logits, logits, command, args, masks)["loss_args"]

    # one-hot: a neighbour is as wrong as a far level; ordinal: it costs much less
    torch.testing.assert_close(loss(one_hot, hard_at(near)), loss(one_hot, hard_at(far)))
    assert loss(ordinal, soft_at(near)) < 0.2 * loss(ordinal, soft_at(far))
    assert loss(ordinal, soft_at(target)) < loss(ordinal, soft_at(near))


def test_ordinal_loss_is_a_kl_divergence_that_keeps_discrete_one_hot(batch):
    from deepcad_lit.models.loss import ordinal_targets

    command, args = batch
    loss = CADLoss(macro.CMD_ARGS_MASK, discrete_args=macro.DISCRETE_ARGS, ordinal_sigma=1.5)
    masks = loss.masks(command)
    cls = args[masks.args] + 1
    param = torch.arange(16).expand_as(masks.args)[masks.args]
    discrete = torch.as_tensor(macro.DISCRETE_MASK)[param]
    cmd_logits = torch.randn(*command.shape, macro.N_COMMANDS)
    target, _ = ordinal_targets(1.5)
    # the prediction equal to the target distribution (one-hot for discrete) scores ~0
    exact = torch.where(discrete.unsqueeze(-1), F.one_hot(cls, 257).float() * 1e4 - 5e3,
                        torch.log(target[cls].clamp_min(1e-30)))
    assert float(loss(cmd_logits, exact, command, args, masks)["loss_args"]) < 1e-3
    # random logits: the discrete terms are their cross-entropy, the rest KL by hand
    torch.manual_seed(3)
    logits = torch.randn(len(cls), 257, requires_grad=True)
    got = loss(cmd_logits, logits, command, args, masks)["loss_args"]
    logp = torch.log_softmax(logits, -1)
    by_hand = torch.stack([
        F.cross_entropy(logits[i], cls[i]) if discrete[i] else
        F.kl_div(logp[i], target[cls[i]], reduction="sum") for i in range(len(cls))]).mean()
    torch.testing.assert_close(got, by_hand, rtol=1e-4, atol=1e-5)
    got.backward()
    assert logits.grad.abs().max() > 0
    with pytest.raises(ValueError, match="one of them"):
        CADLoss(macro.CMD_ARGS_MASK, discrete_args=macro.DISCRETE_ARGS, ordinal_sigma=1.0,
                label_smoothing=0.1)
    with pytest.raises(ValueError, match="quantised"):
        CADLoss(macro.CMD_ARGS_MASK, quantized=False, discrete_args=macro.DISCRETE_ARGS,
                ordinal_sigma=1.0)
    with pytest.raises(ValueError, match="discrete_args"):
        CADLoss(macro.CMD_ARGS_MASK, ordinal_sigma=1.0)


def test_loss_accepts_the_masked_head(batch):
    command, args = batch
    net = small_net()
    loss = CADLoss(macro.CMD_ARGS_MASK)
    masks = loss.masks(command)
    hidden = net.decode_hidden(net.encode(command, args))
    cmd_logits = net.command_logits(hidden)
    full = loss(cmd_logits, net.args_logits(hidden), command, args)
    sparse = loss(cmd_logits, net.args_logits(hidden, masks.args), command, args, masks)
    torch.testing.assert_close(full["loss"], sparse["loss"])


def test_network_for_alt_trans_has_18_parameters(real_vectors):
    rep = get_representation("trans")
    net = CADTransformer.from_representation("trans", **SMALL).eval()
    command, args = encoded_batch(rep, real_vectors[:6])
    cmd_logits, args_logits = net(command, args)
    assert args_logits.shape == (6, 60, 18, 257)
    out = CADLoss(rep.cmd_args_mask)(cmd_logits, args_logits, command, args)
    assert torch.isfinite(out["loss"])


def encoded_batch(rep, vectors) -> tuple[torch.Tensor, torch.Tensor]:
    """Release vectors -> a padded batch of the representation (the dataset's padding)."""
    pairs = [pad_encoded(rep.encode(v), rep.quantized) for v in vectors]
    return (torch.from_numpy(np.stack([c for c, _ in pairs])),
            torch.from_numpy(np.stack([a for _, a in pairs])))


@pytest.mark.parametrize("arch", ["paper", "release"])
def test_regression_network_and_loss(real_vectors, arch):
    """Alt-Regr: values regressed (MSE), discrete parameters classified (CE); on the paper's
    network and on the release's with the same head (Table 2's methods share one network)."""
    from deepcad_lit.models import ReleaseCADTransformer, build_network
    rep = get_representation("regr")
    cls = CADTransformer if arch == "paper" else ReleaseCADTransformer
    net = cls.from_representation(rep, **SMALL)
    assert not net.quantized and net.discrete_args == rep.discrete_args
    assert net.n_discrete_classes == 4 and net.config["quantized"] is False
    assert not hasattr(net.embedding, "arg")            # values go through a Linear
    rebuilt = build_network(net.config)                 # what a checkpoint's config rebuilds
    rebuilt.load_state_dict(net.state_dict())
    command, args = encoded_batch(rep, real_vectors[:8])
    assert args.dtype == torch.float32
    cmd_logits, out = net(command, args)
    assert out.shape == (8, 60, 16, 1 + net.n_discrete_classes)
    loss = CADLoss(rep.cmd_args_mask, quantized=False, discrete_args=rep.discrete_args)
    losses = loss(cmd_logits, out, command, args)
    used = torch.as_tensor(rep.cmd_args_mask)[command]
    discrete = torch.zeros(16, dtype=torch.bool)
    discrete[list(rep.discrete_args)] = True
    cont, disc = used & ~discrete, used & discrete
    assert disc.any() and cont.any()
    mse = F.mse_loss(out[cont][:, 0], args[cont], reduction="sum")
    ce = F.cross_entropy(out[disc][:, 1:], args[disc].long(), reduction="sum")
    torch.testing.assert_close(losses["loss_args"], (mse + ce) / used.sum())
    losses["loss"].backward()
    # prediction: discrete parameters are class indices, continuous ones values, unused -1
    pc, pa = net.eval().predict(net.encode(command, args), torch.as_tensor(rep.cmd_args_mask))
    p_used = torch.as_tensor(rep.cmd_args_mask)[pc]
    assert (pa[~p_used] == -1).all()
    p_disc = p_used & discrete
    assert (pa[p_disc] == pa[p_disc].round()).all()
    assert ((pa[p_disc] >= 0) & (pa[p_disc] < net.n_discrete_classes)).all()


@pytest.mark.parametrize("arch", ["paper", "release"])
def test_regression_refuses_the_ordinal_levers(arch):
    """The ordinal targets and the ordinal start are for levels: with the regression
    representation each is refused with the reason and the key, not ignored."""
    from deepcad_lit.models import ReleaseCADTransformer
    rep = get_representation("regr")
    cls = CADTransformer if arch == "paper" else ReleaseCADTransformer
    with pytest.raises(ValueError, match="regression representation has none.*"
                                         "model.net.arg_embed_init"):
        cls.from_representation(rep, **SMALL, arg_embed_init="ordinal")
    with pytest.raises(ValueError, match="not the regression representation.*"
                                         "model.ordinal_sigma=0"):
        CADLoss(rep.cmd_args_mask, quantized=False, discrete_args=rep.discrete_args,
                ordinal_sigma=1.0)


@pytest.mark.parametrize("name", ["ours", "rel", "trans", "arcmid"])
def test_ordinal_levers_fit_every_quantised_representation(real_vectors, name):
    """The recipe's ordinal targets and start on each quantised representation of Table 2
    (the release's network, as the recipe): the discrete parameters (f, b, u; arcmid has no
    f) keep one-hot targets, the loss is finite and a step's gradient reaches the levels."""
    from deepcad_lit.models import ReleaseCADTransformer
    rep = get_representation(name)
    torch.manual_seed(0)
    net = ReleaseCADTransformer.from_representation(rep, **SMALL, arg_embed_init="ordinal")
    loss = CADLoss(rep.cmd_args_mask, quantized=True, discrete_args=rep.discrete_args,
                   ordinal_sigma=1.0)
    assert loss.discrete.nonzero().flatten().tolist() == sorted(rep.discrete_args)
    command, args = encoded_batch(rep, real_vectors[:8])
    out = loss(*net(command, args), command, args)
    assert torch.isfinite(out["loss"]) and out["loss_args"] > 0
    out["loss"].backward()
    assert net.embedding.arg.weight.grad[1:].abs().sum() > 0


def test_predict_writes_levels_for_used_parameters_only(batch):
    command, args = batch
    net = small_net().eval()
    mask = torch.as_tensor(macro.CMD_ARGS_MASK)
    pc, pa = net.predict(net.encode(command, args), mask)
    assert pc.shape == command.shape and pa.shape == args.shape
    used = mask[pc]
    assert (pa[~used] == -1).all()
    assert ((pa[used] >= -1) & (pa[used] <= 255)).all()
    # the argmax of the full head, where used
    cmd_logits, args_logits = net.decode(net.encode(command, args))
    assert torch.equal(pc, cmd_logits.argmax(-1))
    assert torch.equal(pa[used], args_logits.argmax(-1)[used] - 1)


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="n_heads"):
        CADTransformer(d_model=30, n_heads=8)


def test_decoding_only_the_scored_rows_gives_their_full_values(batch):
    """Training decodes the rows the loss scores only: those rows equal the full decoding,
    and so do the losses and their gradients."""
    command, args = batch
    net = small_net(dropout=0.0)
    loss = CADLoss(macro.CMD_ARGS_MASK)
    masks = loss.masks(command)
    z = net.encode(command, args)
    full = net.decode_hidden(z)
    packed = net.decode_hidden(z, masks.rows)
    assert packed.shape == (int(masks.rows.sum()), SMALL["d_model"])
    torch.testing.assert_close(packed, full[masks.rows], atol=1e-5, rtol=1e-4)
    l_full = loss(net.command_logits(full), net.args_logits(full, masks.args), command, args,
                  masks)["loss"]
    l_packed = loss(net.command_logits(packed), net.args_logits(packed, masks.args[masks.rows]),
                    command, args, masks)["loss"]
    torch.testing.assert_close(l_packed, l_full)
    g_full = torch.autograd.grad(l_full, list(net.parameters()), retain_graph=True,
                                 allow_unused=True)
    g_packed = torch.autograd.grad(l_packed, list(net.parameters()), allow_unused=True)
    for a, b in zip(g_full, g_packed):
        if a is not None or b is not None:
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-3)


def test_bf16_autocast_trains(batch):
    """trainer.precision=bf16-mixed runs the network under torch.autocast(bfloat16): the
    fused table, packing and masked head work there too, the loss stays float32."""
    command, args = batch
    net = small_net()
    loss = CADLoss(macro.CMD_ARGS_MASK)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        masks = loss.masks(command)
        z = net.encode(command, args)
        hidden = net.decode_hidden(z, masks.rows)
        out = loss(net.command_logits(hidden), net.args_logits(hidden, masks.args[masks.rows]),
                   command, args, masks)
    assert z.dtype == torch.bfloat16 and out["loss"].dtype == torch.float32
    out["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)
    with torch.no_grad():
        full = loss(*net(command, args), command, args)["loss"]
    assert out["loss"].item() == pytest.approx(full.item(), rel=0.05)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float16])
def test_keep_mask_is_bernoulli_with_the_stated_probability(dtype):
    """The integer-built dropout mask: only 0.0 / 1.0 of the asked dtype, the keep share
    within 5 standard errors of the returned probability (itself p to 3e-5), independent
    draws."""
    from deepcad_lit.models.autoencoder import keep_mask
    n = 400_000
    a, prob = keep_mask((n,), 0.1, dtype, torch.device("cpu"))
    b, _ = keep_mask((n,), 0.1, dtype, torch.device("cpu"))
    assert a.dtype == dtype and set(torch.unique(a.float()).tolist()) == {0.0, 1.0}
    assert abs(prob - 0.9) < 3e-5
    se = (prob * (1 - prob) / n) ** 0.5
    assert abs(a.float().mean().item() - prob) < 5 * se
    both = (a.float() * b.float()).mean().item()          # independent: prob^2
    assert abs(both - prob ** 2) < 5 * se
    odd = keep_mask((3, 7, 5), 0.25, dtype, torch.device("cpu"))[0]   # n not a lane multiple
    assert odd.shape == (3, 7, 5)


def test_dropout_keeps_the_expectation_and_masks_the_gradient():
    from deepcad_lit.models.autoencoder import Dropout
    torch.manual_seed(0)
    drop = Dropout(0.1)
    x = torch.ones(1000, 500, requires_grad=True)
    y = drop(x)
    assert y.mean().item() == pytest.approx(1.0, abs=5e-3)
    y.sum().backward()
    assert torch.equal(x.grad, y.detach())            # d(x * m / q)/dx = m / q = y at x = 1
    drop.eval()
    assert torch.equal(drop(x), x)


def test_attention_dropout_keeps_the_expectation():
    """Dropout on the attention weights (the release's 0.1; CPU training takes the math path
    with the integer-lane mask): each draw differs, their mean is the eval output, the masked
    keys get no attention and the gradient flows."""
    from deepcad_lit.models.autoencoder import SelfAttention
    torch.manual_seed(0)
    attn = SelfAttention(32, 4, attn_dropout=0.25)
    x = torch.randn(16, 12, 32, requires_grad=True)
    attn.train()
    draws = torch.stack([attn(x) for _ in range(400)]).detach()
    assert not torch.equal(draws[0], draws[1])
    attn.eval()
    expected = attn(x).detach()
    assert (draws.mean(0) - expected).abs().mean() < 0.05 * expected.abs().mean()
    attn.train()
    attn(x).sum().backward()
    assert x.grad.abs().sum() > 0


@pytest.mark.parametrize("masked", [False, True])
def test_math_attention_is_the_fused_kernel(masked):
    """The bf16 training path's two matmuls compute what scaled_dot_product_attention does
    (checked in fp32, with and without a key mask), and a bf16 step stays near fp32."""
    from deepcad_lit.models.autoencoder import SelfAttention
    torch.manual_seed(0)
    attn = SelfAttention(64, 4)
    q, k, v = (torch.randn(3, 4, 9, 16) for _ in range(3))
    mask = torch.ones(3, 9, dtype=torch.bool)
    if masked:
        mask[0, 4:] = False
        mask[2, 1:] = False
    key_mask = mask[:, None, None, :] if masked else None
    ref = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask)
    assert torch.allclose(attn._math_attention(q, k, v, key_mask), ref, atol=1e-6)
    x = torch.randn(3, 9, 64)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y16 = attn(x)                                   # grad enabled: the matmul path
    assert torch.allclose(y16.float(), attn(x), atol=0.05)


@pytest.mark.parametrize("n_groups", [2, 5])
def test_length_groups_encode_what_one_padded_layout_does(batch, n_groups):
    """Attention per group of similar length (LengthGroups) gives the z of one layout
    padded to the longest model (n_groups=1), in any order of the batch."""
    from deepcad_lit.models import autoencoder as ae
    command, args = batch
    net = small_net().eval()
    mask = valid_rows(command)

    def z_with(groups: int) -> torch.Tensor:
        packing = ae.LengthGroups(mask, n_groups=groups)
        x = net.embedding(command.flatten()[packing.index],
                          args.reshape(-1, args.shape[-1])[packing.index],
                          packing.index % command.shape[1])
        for block in net.encoder:
            x = block(x, packing)
        return torch.tanh(net.bottleneck(packing.mean(x)))

    with torch.no_grad():
        assert torch.allclose(z_with(n_groups), z_with(1), atol=1e-5)
        assert torch.allclose(net.encode(command, args), z_with(1), atol=1e-5)


def test_first_decoder_block_shortcut_is_the_general_path(batch):
    """Without dropout the first decoder block normalises its (shared) rows once and
    broadcasts z; keeping every row forces the general path: the same hidden states."""
    from deepcad_lit.models.autoencoder import Packing
    command, args = batch
    net = CADTransformer(n_layers_dec=1, d_model=64, n_heads=4, dim_ff=128, d_z=64,
                         arg_embed_dim=16).eval()
    with torch.no_grad():
        z = net.encode(command, args)
        fast = net.decode_hidden(z)                               # (B, L, d)
        rows = torch.ones(fast.shape[:2], dtype=torch.bool)
        general = net.decode_hidden(z, rows)                      # (B * L, d), via keep
    assert torch.allclose(fast.reshape(-1, fast.shape[-1]), general, atol=1e-5)


@pytest.mark.parametrize("arch", ["paper", "release"])
def test_ordinal_embedding_start_keeps_the_parameters_and_rebuilds(arch):
    from deepcad_lit.models import ReleaseCADTransformer, build_network
    from deepcad_lit.models.embedding import ordinal_table

    cls = CADTransformer if arch == "paper" else ReleaseCADTransformer
    torch.manual_seed(0)
    plain = cls(**SMALL)
    torch.manual_seed(0)
    net = cls(**SMALL, arg_embed_init="ordinal")
    w = net.embedding.arg.weight.detach()
    # the levels start at the table; the unused class as before (zero: the release's padding)
    torch.testing.assert_close(w[1:], ordinal_table(256, w.shape[1]))
    torch.testing.assert_close(w[0], plain.embedding.arg.weight.detach()[0])
    near = torch.cosine_similarity(w[101], w[102], dim=0)
    far = torch.cosine_similarity(w[101], w[201], dim=0)
    assert near > 0.9 > 0.3 > far
    # the same parameters, and a checkpoint's config rebuilds it (an older one without the key
    # too: a normal start)
    assert [(k, v.shape) for k, v in net.state_dict().items()] == \
        [(k, v.shape) for k, v in plain.state_dict().items()]
    assert net.config["arg_embed_init"] == "ordinal"
    rebuilt = build_network(net.config)
    rebuilt.load_state_dict(net.state_dict())
    old = {k: v for k, v in plain.config.items() if k != "arg_embed_init"}
    assert build_network(old).config["arg_embed_init"] == "normal"
    with pytest.raises(ValueError, match="arg_init"):
        cls(**SMALL, arg_embed_init="uniform")
