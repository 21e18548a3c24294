"""Whole models (MG, SMG, STMG at tiny sizes): invertibility, per-frame log-det against the
autograd Jacobian, gradients, save/load, step-by-step == whole window, masks, bf16."""

from __future__ import annotations

import io
from dataclasses import replace

import numpy as np
import pytest
import torch

from conftest import needs_native_bf16
from graphmoglow import skeleton as sk
from graphmoglow.errors import GraphMoGlowError
from graphmoglow.features import split
from graphmoglow.flows import ActNorm, AffineCoupling, InvConv1x1
from graphmoglow.models import ModelConfig, build_model

SKEL = sk.get("bandai21")
D = SKEL.pose_dim + 3
H = 4
VARIANTS = [("mg", None), ("mg", "graph"), ("smg", None), ("stmg", None)]


def _model(name, layout=None, dtype=torch.float64, **kw):
    rng = np.random.default_rng(0)
    cfg = ModelConfig(model=name, layout=layout, flow_steps=3, hidden=6, history=H, gcn_features=3,
                      stgcn_features=3, stgcn_layers=1, temporal_kernel=3, **kw)
    model = build_model(cfg, SKEL, rng.normal(size=D) * 5, rng.uniform(0.5, 3.0, size=D)).to(dtype)
    # Random (non-zero) coupling outputs, so the couplings are not volume preserving.
    for mod in model.modules():
        if hasattr(mod, "out") and isinstance(mod.out, torch.nn.Linear):
            torch.nn.init.normal_(mod.out.weight, std=0.1)
    x = _clips(3, H + 4, dtype)
    model.data_init(x)
    model.eval()
    return model, x


def _clips(b, t, dtype=torch.float64):
    g = torch.Generator().manual_seed(7)
    return (torch.randn(b, t, D, generator=g) * 4).to(dtype)


@pytest.mark.parametrize("name,layout", VARIANTS)
@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-4), (torch.float64, 1e-10)])
def test_invert_whole_model(name, layout, dtype, tol):
    model, x = _model(name, layout, dtype)
    xs = model._standardise(x)
    cond = model._conditioning(xs, None)
    target = model._to_nodes(split(xs[:, H:])[0])
    z, ld, _ = model.flow(target, cond)
    back, ld_inv, _ = model.flow.inverse(z, cond)
    assert (back - target).norm() / target.norm() < tol
    assert torch.allclose(ld, -ld_inv, atol=1e-3 if dtype == torch.float32 else 1e-9)


@pytest.mark.parametrize("name,layout", VARIANTS)
def test_logdet_equals_jacobian_whole_model(name, layout):
    model, x = _model(name, layout)
    _, logdet, _ = model.encode(x)
    for t in (0, 2):  # first target frame and one with carried LSTM state
        def f(pose, t=t):
            xx = x.clone()
            xx[0, H + t, : model.pose_dim] = pose
            return model.encode(xx[:1])[0][0, t]
        jac = torch.autograd.functional.jacobian(f, x[0, H + t, : model.pose_dim])
        assert torch.allclose(torch.linalg.slogdet(jac)[1], logdet[0, t], atol=1e-8)


@pytest.mark.parametrize("name,layout", VARIANTS)
def test_gradients_reach_every_parameter_whole_model(name, layout):
    model, x = _model(name, layout, torch.float32, history_dropout=0.0)
    model.train()
    (-model.log_prob(x).mean()).backward()
    for n, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, n


@pytest.mark.parametrize("name,layout", VARIANTS)
def test_step_chain_equals_window_and_sample_step_inverts_encode(name, layout):
    model, x = _model(name, layout, mask_channel=(name == "stmg"))
    mask = torch.rand(x.shape[0], x.shape[1], SKEL.n_joints) > 0.3
    full = model.log_prob(x, history_mask=mask)
    state = model.initial_state(x.shape[0])
    steps = []
    for t in range(H, x.shape[1]):
        hist, ctrl, pose = x[:, t - H : t], x[:, t, -3:], x[:, t, :-3]
        lp, new_state = model.log_prob_step(hist, ctrl, pose, state, history_mask=mask[:, t - H : t])
        steps.append(lp)
        # sample_step with the frame's own z reproduces the frame and the state.
        z = model.encode(torch.cat([hist, x[:, t : t + 1]], 1), mask[:, t - H : t + 1], state)[0][:, 0]
        gen, s_state = model.sample_step(hist, ctrl, state, history_mask=mask[:, t - H : t], z=z)
        assert torch.allclose(gen, pose, atol=1e-8)
        assert all(torch.allclose(a, b, atol=1e-10) for (a, _), (b, _) in zip(s_state, new_state))
        state = new_state
    assert (torch.stack(steps, 1) - full).abs().max() < 1e-5


def test_log_prob_step_of_a_sample_is_the_density_of_its_z():
    model, x = _model("stmg")
    state = model.initial_state(2)
    z = torch.randn(2, model.pose_dim, dtype=torch.float64)
    pose, _ = model.sample_step(x[:2, :H], x[:2, H, -3:], state, z=z)
    lp, _ = model.log_prob_step(x[:2, :H], x[:2, H, -3:], pose, state)
    window = torch.cat([x[:2, :H], torch.cat([pose, x[:2, H, -3:]], -1)[:, None]], 1)
    z_back, logdet, _ = model.encode(window)
    assert torch.allclose(z_back[:, 0], z, atol=1e-9)
    expect = -0.5 * (z**2).sum(-1) - 0.5 * model.pose_dim * np.log(2 * np.pi) + logdet[:, 0]
    assert torch.allclose(lp, expect, atol=1e-9)


def test_float32_step_chain_close():
    model, x = _model("mg", dtype=torch.float32)
    full = model.log_prob(x)
    state, out = model.initial_state(x.shape[0]), []
    for t in range(H, x.shape[1]):
        lp, state = model.log_prob_step(x[:, t - H : t], x[:, t, -3:], x[:, t, :-3], state)
        out.append(lp)
    assert ((torch.stack(out, 1) - full).abs() / full.abs()).max() < 1e-5


@pytest.mark.parametrize("name", ["mg", "stmg"])
def test_save_load_identical_log_prob_and_no_reinit(name):
    model, x = _model(name, dtype=torch.float32)
    before = model.log_prob(x)
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    torch.manual_seed(99)  # a different init: everything must come from the file
    fresh = build_model(model.config, SKEL, np.zeros(D), np.ones(D))
    fresh.load_state_dict(torch.load(buf))
    fresh.train()
    fresh.data_init(x * 3)  # initialised flag loaded: must be a no-op
    fresh.eval()
    assert torch.equal(fresh.log_prob(x), before)


def test_masked_markers_are_filled_before_conditioning():
    model, x = _model("smg", history_dropout=0.0, mask_fill="zero")
    mask = torch.ones(x.shape[0], x.shape[1], SKEL.n_joints, dtype=torch.bool)
    mask[:, :H, list(SKEL.groups["right_arm"])] = False
    y = x.clone()
    for j in SKEL.groups["right_arm"]:
        y[:, :H, 3 * j : 3 * j + 3] += 50.0  # hidden values must not matter
    assert torch.allclose(model.log_prob(x, mask), model.log_prob(y, mask))
    assert not torch.allclose(model.log_prob(x), model.log_prob(y))
    # "zero" fill is the paper's M_b (.) X: identical to zeroing the markers by hand.
    z = x.clone()
    for j in SKEL.groups["right_arm"]:
        z[:, :H, 3 * j : 3 * j + 3] = 0.0
    assert torch.allclose(model.log_prob(x, mask), model.log_prob(z))


def test_bad_input():
    model, x = _model("mg")
    with pytest.raises(GraphMoGlowError, match="channels"):
        model.log_prob(x[..., :-1])
    with pytest.raises(GraphMoGlowError, match="more than history"):
        model.log_prob(x[:, :H])
    with pytest.raises(GraphMoGlowError, match="history has"):
        model.log_prob_step(x[:, : H - 1], x[:, H, -3:], x[:, H, :-3], model.initial_state(x.shape[0]))
    with pytest.raises(GraphMoGlowError, match="graph"):
        ModelConfig(model="smg", layout="flat").validate()


def test_smg_is_stmg_with_the_temporal_convolution_off():
    # Paper Sec. IV-B: SMG = STMG with the ST-GCN block's temporal convolution turned off:
    # the same history block and feature sizes, temporal kernel 1.
    smg, _ = _model("smg")
    stmg, _ = _model("stmg")
    assert smg.encoder.blocks is not None and stmg.encoder.blocks is not None
    assert [b.tcn.kernel_size for b in smg.encoder.blocks] == [(1, 1)]
    assert [b.tcn.kernel_size for b in stmg.encoder.blocks] == [(3, 1)]
    assert smg.encoder.out_dim == stmg.encoder.out_dim
    # With kernel 1, the features of a history frame depend on that frame alone.
    x = torch.randn(2, H, SKEL.n_joints, 3, dtype=torch.float64)
    y = x.clone()
    y[:, 0] += 1.0
    assert torch.equal(smg.encoder.blocks[0](x)[:, 1:], smg.encoder.blocks[0](y)[:, 1:])
    assert not torch.allclose(stmg.encoder.blocks[0](x)[:, 1:], stmg.encoder.blocks[0](y)[:, 1:])
    raw, _ = _model("smg", history_net="flat")  # the raw-history variant, under its own name
    assert raw.encoder.blocks is None
    with pytest.raises(GraphMoGlowError, match="stgcn"):
        ModelConfig(model="stmg", history_net="flat").validate()


def test_mean_fill_puts_hidden_markers_at_the_training_mean():
    model, x = _model("stmg", mask_fill="mean")
    arm = list(SKEL.groups["right_arm"])
    mask = torch.ones(x.shape[0], x.shape[1], SKEL.n_joints, dtype=torch.bool)
    mask[:, :H, arm] = False
    by_hand = x.clone()
    zeroed = x.clone()
    for j in arm:
        by_hand[:, :H, 3 * j : 3 * j + 3] = model.mean[3 * j : 3 * j + 3]
        zeroed[:, :H, 3 * j : 3 * j + 3] = 0.0
    masked = model.log_prob(x, mask)
    assert torch.allclose(masked, model.log_prob(by_hand), atol=1e-12)
    assert not torch.allclose(masked, model.log_prob(zeroed))  # not the "zero" fill


@needs_native_bf16
@pytest.mark.parametrize("name", ["mg", "stmg"])
def test_bf16_keeps_logdets_in_float32(name):
    model, x = _model(name, dtype=torch.float32)
    fast = build_model(model.config, SKEL, np.zeros(D), np.ones(D), bf16=True)
    fast.load_state_dict(model.state_dict())
    fast.eval()
    assert fast.bf16 and not model.bf16
    parts: dict[str, list[torch.Tensor]] = {"fp32": [], "bf16": []}
    for key, m in (("fp32", model), ("bf16", fast)):
        for mod in m.modules():
            if isinstance(mod, (ActNorm, InvConv1x1, AffineCoupling)):
                mod.register_forward_hook(lambda _m, _i, out, key=key: parts[key].append(out[1]))
    lp32, lp16 = model.log_prob(x), fast.log_prob(x)
    assert len(parts["bf16"]) == 3 * model.config.flow_steps
    for a, b in zip(parts["fp32"], parts["bf16"], strict=True):
        assert b.dtype == torch.float32 and b.shape == (x.shape[0], x.shape[1] - H)
        assert torch.allclose(a, b, rtol=0, atol=0.05)
    # ActNorm's and the 1x1 conv's log-dets do not depend on the autocast nets at all.
    assert all(torch.equal(a, b) for a, b in zip(parts["fp32"][0::3], parts["bf16"][0::3]))
    assert all(torch.equal(a, b) for a, b in zip(parts["fp32"][1::3], parts["bf16"][1::3]))
    assert lp16.dtype == torch.float32
    assert not torch.equal(lp16, lp32)  # the nets did run in bfloat16 ...
    assert ((lp16 - lp32).abs() / lp32.abs()).max() < 1e-2  # ... and the likelihood barely moved
    fast.set_bf16(False)
    assert torch.equal(fast.log_prob(x), lp32)


@pytest.mark.parametrize("dropout", ["history_dropout", "marker_dropout"])
def test_dropout_changes_the_likelihood_in_training_only(dropout):
    other = "marker_dropout" if dropout == "history_dropout" else "history_dropout"
    model, x = _model("smg", **{dropout: 0.5, other: 0.0})
    assert getattr(model.encoder, dropout) == 0.5 and getattr(model.encoder, other) == 0.0
    plain = build_model(replace(model.config, **{dropout: 0.0}), SKEL, np.zeros(D), np.ones(D)).double()
    plain.load_state_dict(model.state_dict())  # same weights, no dropout
    plain.eval()
    assert torch.equal(model.log_prob(x), plain.log_prob(x))  # eval: dropout off
    model.train()
    torch.manual_seed(0)
    assert not torch.allclose(model.log_prob(x), plain.log_prob(x))


@pytest.mark.parametrize("name,layout,layers", [("mg", None, 1), ("mg", None, 2), ("mg", "graph", 2), ("stmg", None, 2)])
def test_split_conditioning_gives_the_same_likelihood_and_gradient(name, layout, layers, monkeypatch):
    # map's iterates change only the hidden entries: with `varying`, an MG projects the rest of
    # its conditioning once per cache (nets.recurrent.SplitConditioning) and runs the LSTM's first
    # layer step by step.  Same log-likelihood and the same gradient at the varying entries, also
    # at a later call with the cache filled; an STMG (whose ST-GCN mixes every entry) ignores it.
    from graphmoglow.nets import recurrent

    monkeypatch.setattr(recurrent, "SPLIT_MIN_BATCH", 1)
    calls = []
    real = recurrent.CouplingNet._split_lstm
    monkeypatch.setattr(recurrent.CouplingNet, "_split_lstm", lambda self, *a: calls.append(1) or real(self, *a))
    model, _ = _model(name, layout, lstm_layers=layers)
    x = _clips(3, H + 6)
    vary = torch.zeros(x.shape, dtype=torch.bool)
    vary[:, 2:5, 9:18] = True
    cache = {}
    for shift in (0.0, 1.5):  # the second call reads the cache the first filled
        x_now = torch.where(vary, x + shift, x)
        for history_from in (None, "detached"):
            a, b = x_now.clone().requires_grad_(True), x_now.clone().requires_grad_(True)
            la = model.log_prob(a, history_from=None if history_from is None else a.detach())
            lb = model.log_prob(b, history_from=None if history_from is None else b.detach(), varying=(vary, cache))
            (ga,), (gb,) = torch.autograd.grad(la.sum(), a), torch.autograd.grad(lb.sum(), b)
            torch.testing.assert_close(lb, la, rtol=0, atol=1e-10)
            torch.testing.assert_close(gb[vary], ga[vary], rtol=0, atol=1e-10)
    assert (len(calls) > 0) == (name == "mg")  # the split path ran for MG, and only for MG
    if name == "mg":
        assert cache["columns"].numel() == 9 * H  # the 9 varying coordinates in each of the H history slots
