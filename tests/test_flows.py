"""Invertible layers: inverse(forward(x)) == x, log-det == log|det| of the autograd Jacobian,
gradients reach every parameter, save/load keeps the likelihood and ActNorm's init flag."""

from __future__ import annotations

import io

import pytest
import torch

from graphmoglow.flows import ActNorm, AffineCoupling, FlowStep, Glow, InvConv1x1
from graphmoglow.nets.recurrent import CouplingNet

V, C, B, T, P = 3, 4, 2, 3, 5


def _coupling(nodes=V, channels=C, split=2, cond=P):
    net = CouplingNet(nodes, split, channels - split, cond, hidden=6, lstm_layers=2)
    # Zero-initialised output would make the coupling trivially volume-preserving: perturb it.
    torch.nn.init.normal_(net.out.weight, std=0.3)
    torch.nn.init.normal_(net.out.bias, std=0.3)
    return AffineCoupling(split, net)


def _layers():
    an = ActNorm(V, C)
    an.initialize(torch.randn(B, T, V, C) * 3 + 1)
    return {"actnorm": an, "invconv": InvConv1x1(V, C), "coupling": _coupling(),
            "glow": Glow([FlowStep(V, C, _coupling()) for _ in range(2)])}


def _fwd(layer, x, cond):
    out = layer(x, cond) if isinstance(layer, (AffineCoupling, Glow)) else layer(x)
    return out[0], out[1]


def _inv(layer, z, cond):
    out = layer.inverse(z, cond) if isinstance(layer, (AffineCoupling, Glow)) else layer.inverse(z)
    return out[0], out[1]


def _init_glow(layer, x, cond):
    if isinstance(layer, Glow):
        layer.train()
        with torch.no_grad():
            layer(x, cond)
    layer.eval()


@pytest.mark.parametrize("name", ["actnorm", "invconv", "coupling", "glow"])
@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-4), (torch.float64, 1e-10)])
def test_invert_layers(name, dtype, tol):
    layer = _layers()[name].to(dtype)
    x = torch.randn(B, T, V, C, dtype=dtype)
    cond = torch.randn(B, T, P, dtype=dtype)
    _init_glow(layer, x, cond)
    z, ld = _fwd(layer, x, cond)
    x2, ld_inv = _inv(layer, z, cond)
    assert (x2 - x).norm() / x.norm() < tol
    assert torch.allclose(ld, -ld_inv, atol=tol * 10)
    assert not torch.allclose(z, x)  # the layer does something


@pytest.mark.parametrize("name", ["actnorm", "invconv", "coupling", "glow"])
def test_logdet_equals_jacobian(name):
    layer = _layers()[name].double()
    x = torch.randn(1, T, V, C, dtype=torch.float64)
    cond = torch.randn(1, T, P, dtype=torch.float64)
    _init_glow(layer, x, cond)
    _, ld = _fwd(layer, x, cond)
    # Per frame: the Jacobian of frame t's output wrt frame t's input (the LSTM carries
    # only x_b1, which the coupling passes through, so the full Jacobian is block-triangular).
    for t in range(T):
        def f(xt, t=t):
            xx = x.clone()
            xx[0, t] = xt.reshape(V, C)
            return _fwd(layer, xx, cond)[0][0, t].reshape(-1)
        jac = torch.autograd.functional.jacobian(f, x[0, t].reshape(-1))
        assert torch.allclose(torch.linalg.slogdet(jac)[1], ld[0, t], atol=1e-8)


@pytest.mark.parametrize("name", ["actnorm", "invconv", "coupling", "glow"])
def test_logdet_gradients_reach_every_parameter(name):
    layer = _layers()[name]
    x = torch.randn(B, T, V, C)
    cond = torch.randn(B, T, P)
    _init_glow(layer, x, cond)
    layer.train()
    z, ld = _fwd(layer, x, cond)
    (z.pow(2).sum() - ld.sum()).backward()
    for n, p in layer.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, n


def test_invconv_cache_refreshes_when_weights_change():
    conv = InvConv1x1(V, C)
    z = torch.randn(B, T, V, C)
    with torch.no_grad():
        x1, _ = conv.inverse(z)
        conv.log_s.add_(0.5)  # an optimiser step bumps the version counter the same way
        x2, _ = conv.inverse(z)
        w = conv.weight()
    assert not torch.allclose(x1, x2)
    assert torch.allclose(x2 @ w.T, z, atol=1e-5)


def test_actnorm_initialized_flag_survives_save_load_invert():
    an = ActNorm(V, C)
    an.train()
    x = torch.randn(B, T, V, C) * 5
    z, _ = an(x)
    assert bool(an.initialized)
    buf = io.BytesIO()
    torch.save(an.state_dict(), buf)
    buf.seek(0)
    an2 = ActNorm(V, C)
    an2.load_state_dict(torch.load(buf))
    an2.train()
    z2, _ = an2(torch.randn(B, T, V, C))  # a different batch must not re-initialise it
    assert bool(an2.initialized)
    assert torch.equal(an2.bias, an.bias) and torch.equal(an2.log_scale, an.log_scale)
    x_back, _ = an2.inverse(z)
    assert torch.allclose(x_back, x, atol=1e-4)
