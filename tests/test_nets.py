"""Skeleton partition (spatial configuration, whole-graph distances), S-GCN, ST-GCN."""

from __future__ import annotations

import numpy as np
import torch

from graphmoglow import skeleton as sk
from graphmoglow.nets.graph import hop_distances, kernel_scales, partition_adjacency, partition_subsets
from graphmoglow.nets.sgcn import SpatialGraphConv
from graphmoglow.nets.stgcn import HistoryEncoder


def _subset(member, k, i):
    return set(np.flatnonzero(member[k, i]).tolist())


def test_partition_matches_paper_example():
    s = sk.get("bandai21")
    assert s.centre == 10
    m = partition_subsets(s, 1)
    assert m.shape == (3, 21, 21)
    assert _subset(m, 0, 0) == {0}
    assert _subset(m, 1, 0) == {9}       # closer to the chest
    assert _subset(m, 2, 0) == {1, 5}    # farther: the two hips


def test_partition_uses_whole_graph_distances():
    s = sk.get("bandai21")
    m = partition_subsets(s, 1)
    # Knee (2): 6 hops from the centre, beyond D; its hip (1) is closer, its ankle (3) farther.
    # With distances truncated at D (mmskeleton issue 367) both would be "infinite".
    assert _subset(m, 1, 2) == {1} and _subset(m, 2, 2) == {3}
    m2 = partition_subsets(s, 2)
    assert m2.shape == (5, 21, 21)
    # From the left hip (1), 2 hops: the right hip 5 is as far from the centre; as in ST-GCN
    # (its "root" and "close" matrices merged for d >= 1) it joins the closer 2-hop subset.
    assert _subset(m2, 0, 1) == {1}
    assert _subset(m2, 3, 1) == {5, 9} and _subset(m2, 4, 1) == {3}
    # Every node within D hops lands in exactly one subset.
    d = hop_distances(s.parents)
    assert np.array_equal(m2.sum(0), (d <= 2).astype(int))


def test_partition_worked_example_left_shoulder_at_scale_2():
    # Bandai's left shoulder (13) hangs from the chest (10, the centre); distances to the
    # centre: 13 -> 1, chest 0, upper arm 14 -> 2, spine 9 / neck 11 / right shoulder 17 -> 1,
    # forearm 15 -> 3.  Only the node itself is subset 0; the 2-hop neighbours 9, 11, 17 sit
    # as far from the centre as 13 and join the closer 2-hop subset.
    m = partition_subsets(sk.get("bandai21"), 2)
    assert [_subset(m, k, 13) for k in range(5)] == [{13}, {10}, {14}, {9, 11, 17}, {15}]
    assert all(_subset(m, 0, i) == {i} for i in range(21))


def test_partition_rows_normalised_and_not_tied_to_21_joints():
    parents = (-1, 0, 1, 1, 0)
    s = sk.Skeleton(name="toy", names=tuple("abcde"), parents=parents, centre=1, pairs=(), heels=())
    a = partition_adjacency(s, 2)
    sums = a.sum(2)
    assert np.allclose(sums[sums > 0], 1.0)
    assert a.shape == (5, 5, 5)


def test_kernel_scales_schedule():
    assert kernel_scales(16) == [1] * 10 + [2] * 4 + [3] * 2
    assert kernel_scales(8) == [1] * 5 + [2] * 2 + [3]
    assert kernel_scales(1) == [1]


def test_sgcn_equals_explicit_sum():
    s = sk.get("bandai21")
    a = partition_adjacency(s, 2)
    conv = SpatialGraphConv(a, 3, 4)
    x = torch.randn(2, 21, 3)
    w = conv.linear.weight.reshape(5, 4, 3)
    bias = conv.linear.bias.reshape(5, 4)
    at = torch.as_tensor(a)
    expect = sum(at[k] @ (x @ w[k].T + bias[k]) for k in range(5))
    assert torch.allclose(conv(x), expect, atol=1e-5)


def test_stgcn_history_encoder_shape_and_temporal_reach():
    s = sk.get("bandai21")
    enc = HistoryEncoder(partition_adjacency(s, 1), 3, 4, layers=2, kernel=9)
    x = torch.randn(3, 10, 21, 3, requires_grad=True)
    y = enc(x)
    assert y.shape == (3, enc.out_dim) == (3, 2 * 21 * 4)
    # Last-frame features reach 4 frames back per layer (kernel 9, padding 4): frame 1 of
    # 10 after two layers, not frame 0; the time-mean half covers every frame.
    (g_last,) = torch.autograd.grad(y[:, : 21 * 4].sum(), x, retain_graph=True)
    assert g_last[:, 1].abs().sum() > 0 and g_last[:, 0].abs().sum() == 0
    (g_mean,) = torch.autograd.grad(y[:, 21 * 4 :].sum(), x)
    assert g_mean[:, 0].abs().sum() > 0


def test_single_step_cell_matches_lstm_and_follows_weight_changes():
    """The hand-run LSTM step used for sampling equals nn.LSTM, also after the weights change
    in place (optimiser step) or are loaded (the packed weights must be rebuilt)."""
    from graphmoglow.nets.recurrent import CouplingNet

    torch.manual_seed(0)
    net = CouplingNet(nodes=5, in_channels=1, out_channels=2, cond_dim=7, hidden=6, lstm_layers=2).double()
    with torch.no_grad():
        net.out.weight.normal_()
    x1, cond = torch.randn(3, 1, 5, 1, dtype=torch.float64), torch.randn(3, 1, 7, dtype=torch.float64)
    state = (torch.randn(2, 3, 6, dtype=torch.float64), torch.randn(2, 3, 6, dtype=torch.float64))

    def both():
        with torch.enable_grad():
            ref = net(x1, cond, state)  # nn.LSTM path (gradients on)
        with torch.no_grad():
            fast = net(x1, cond, state)  # packed single-step path
        for a, b in zip((ref[0], ref[1], *ref[2]), (fast[0], fast[1], *fast[2])):
            assert torch.allclose(a, b, atol=1e-12, rtol=0)

    both()
    with torch.no_grad():
        for p in net.lstm.parameters():
            p.add_(0.3 * torch.randn_like(p))
    both()
    other = CouplingNet(nodes=5, in_channels=1, out_channels=2, cond_dim=7, hidden=6, lstm_layers=2).double()
    net.load_state_dict(other.state_dict())
    both()
