"""The coupling's conditioning network: [S-GCN on x_b1] -> 2-layer LSTM -> zero-init Linear.

Part of `graphmoglow.nets`, used by `graphmoglow.flows.coupling.AffineCoupling`.  MG feeds
the flattened x_b1 and the conditioning (history + controls) to the LSTM (MoGlow); SMG and
STMG first run an S-GCN over x_b1 as a graph signal (Eq. 11) and feed its flattened
features (Eq. 13).  The last layer is zero-initialised so every coupling starts as a fixed
scale (sigmoid(2)) and zero shift, Glow's trick for a stable start.  The LSTM state (h, c)
is explicit: passed in, returned.  With ``bf16`` (a constructor argument; the owning model
changes it only through `MotionFlow.set_bf16`) the graph convolutions and the LSTM run
under bfloat16 autocast (CPU AMX / GPU tensor cores); the outputs return in the
parameters' dtype (float32) so log-dets stay in float32.

A conditioning whose columns are mostly the same from call to call (``map``'s iterates: the
observed history and the controls) may come as a `SplitConditioning`: the LSTM's first layer
then projects its constant part once per coupling and only the varying columns at each call
(the same gates, up to float rounding; about half the LSTM's multiply-adds on ``map``'s paper
protocol).  It is used in float32 for batches of at least `SPLIT_MIN_BATCH` (the first layer
runs step by step, which costs more than it saves on small batches, and under bf16 the fused
LSTM is as fast); otherwise the full conditioning goes through `nn.LSTM` as always.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from torch import nn

from .sgcn import SGCN

LSTMState = tuple[torch.Tensor, torch.Tensor]


def _lstm_update(gates: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One LSTM cell update from its summed gates (B, 4H), PyTorch's order i, f, g, o -> (h, c)."""
    i, f, g, o = gates.chunk(4, 1)
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c), c

#: the smallest batch a `SplitConditioning` is used for (benchmarks/bench_map_split.py)
SPLIT_MIN_BATCH = 12


class SplitConditioning:
    """A conditioning (B, T, P) of which only the columns `columns` change between the calls
    that share `cache` (a dict the caller keeps, one per set of calls: e.g. one batch and time
    direction of ``map``).  Each coupling net projects the rest once (`projected`)."""

    def __init__(self, cond: torch.Tensor, columns: torch.Tensor, cache: dict):
        self.cond, self.columns, self.cache = cond, columns, cache

    @property
    def shape(self) -> torch.Size:
        return self.cond.shape

    def projected(self, lstm: nn.LSTM) -> torch.Tensor:
        """(B, T, 4H) `lstm`'s first-layer input gates from the conditioning (its columns after
        the `feat` pose features) and both biases: the constant part from the cache (computed
        at the first call), the varying columns now."""
        w = lstm.weight_ih_l0
        feat = w.shape[1] - self.cond.shape[-1]
        key = (id(lstm), w._version, self.cond.shape, self.cond.dtype)
        if key not in self.cache:
            with torch.no_grad():
                const = self.cond.detach().clone()
                const[..., self.columns] = 0
                w_cond = w[:, feat:].to(const.dtype)
                base = torch.addmm((lstm.bias_ih_l0 + lstm.bias_hh_l0).to(const.dtype),
                                   const.reshape(-1, const.shape[-1]), w_cond.t()).reshape(*const.shape[:-1], -1)
                self.cache[key] = base, w_cond[:, self.columns].contiguous()
        base, w_vary = self.cache[key]
        return base + self.cond[..., self.columns] @ w_vary.t()


class CouplingNet(nn.Module):
    """x_b1 (B, T, V, C1), cond (B, T, P), state -> shift, raw (B, T, V, C2), state.

    Arguments:
        nodes: V.
        in_channels: C1, channels of x_b1 per node.
        out_channels: C2, transformed channels per node.
        cond_dim: P, per-frame conditioning features.
        hidden: LSTM hidden units.
        lstm_layers: LSTM layers.
        adjacency: partition tensor for the S-GCN, or None for MG (no graph convolution).
        gcn_features: F, S-GCN channels per node.
        gcn_layers: S-GCN layers.
        bf16: run the S-GCN and the LSTM under bfloat16 autocast.
    """

    def __init__(self, nodes: int, in_channels: int, out_channels: int, cond_dim: int,
                 hidden: int, lstm_layers: int = 2, adjacency: Optional[np.ndarray] = None,
                 gcn_features: int = 16, gcn_layers: int = 2, bf16: bool = False):
        super().__init__()
        self.nodes, self.out_channels = nodes, out_channels
        self.gcn = None if adjacency is None else SGCN(adjacency, in_channels, gcn_features, gcn_layers)
        feat = nodes * (in_channels if adjacency is None else gcn_features)
        self.lstm = nn.LSTM(feat + cond_dim, hidden, num_layers=lstm_layers, batch_first=True)
        self.out = nn.Linear(hidden, 2 * nodes * out_channels)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.bf16 = bf16
        self._step_key: tuple | None = None
        self._step_weights: list[tuple[torch.Tensor, torch.Tensor]] = []

    def forward(self, x1: torch.Tensor, cond: torch.Tensor,
                state: Optional[LSTMState] = None) -> tuple[torch.Tensor, torch.Tensor, LSTMState]:
        b, t = x1.shape[:2]
        dtype = self.out.weight.dtype  # float32 (or float64 in tests), whatever ran inside
        # One frame without gradients (sampling, step-by-step scoring): nn.LSTM re-packs its
        # weights on every call, which costs ~3x the arithmetic at T = 1, so run the cell
        # by hand on weights packed once (`_packed`); same maths, float32 or float64.
        single = t == 1 and not torch.is_grad_enabled()
        projected = (isinstance(cond, SplitConditioning) and not self.bf16 and b >= SPLIT_MIN_BATCH
                     and not single)
        if isinstance(cond, SplitConditioning) and not projected:
            cond = cond.cond
        with torch.autocast(x1.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            g = x1 if self.gcn is None else self.gcn(x1)
            if projected:
                h, state = self._split_lstm(g.reshape(b, t, -1), cond, state)
            else:
                inp = torch.cat([g.reshape(b, t, -1), cond.to(g.dtype)], dim=-1)
                if not single:
                    if state is not None:
                        state = (state[0].to(inp.dtype), state[1].to(inp.dtype))
                    h, state = self.lstm(inp, state)
        if single:
            h, state = self._cell_step(inp[:, 0].to(dtype), state)
            h = h[:, None]
        out = self.out(h.to(dtype)).reshape(b, t, self.nodes, 2, self.out_channels)
        # Carry the state in the parameters' dtype, so chaining is dtype-stable under bf16.
        return out[..., 0, :], out[..., 1, :], (state[0].to(dtype), state[1].to(dtype))

    def _split_lstm(self, feat: torch.Tensor, cond: SplitConditioning,
                    state: Optional[LSTMState]) -> tuple[torch.Tensor, LSTMState]:
        """The stacked LSTM over feat (B, T, F) and `cond`: the first layer step by step from its
        input gates (`SplitConditioning.projected` + the pose features' share), the others by
        `torch.lstm` (the function `nn.LSTM` calls); PyTorch's gate order i, f, g, o."""
        lstm = self.lstm
        b, t, f = feat.shape
        h0, c0 = self._state_or_zeros(state, feat)
        gates = cond.projected(lstm) + feat @ lstm.weight_ih_l0[:, :f].t()
        w_hh = lstm.weight_hh_l0.t()
        h, c, outs = h0[0], c0[0], []
        for k in range(t):
            h, c = _lstm_update(torch.addmm(gates[:, k], h, w_hh), c)
            outs.append(h)
        y = torch.stack(outs, 1)
        if lstm.num_layers == 1:
            return y, (h[None], c[None])
        rest = [getattr(lstm, f"{n}_l{k}") for k in range(1, lstm.num_layers)
                for n in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")]
        y, hn, cn = torch.lstm(y, (h0[1:].contiguous(), c0[1:].contiguous()), rest, True, lstm.num_layers - 1,
                               0.0, False, False, True)
        return y, (torch.cat([h[None], hn]), torch.cat([c[None], cn]))

    def _packed(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per layer ([W_ih | W_hh], b_ih + b_hh), rebuilt whenever a parameter changed
        (optimiser step, load_state_dict: both bump the tensors' version counters)."""
        params = list(self.lstm.parameters())
        key = tuple((p._version, p.data_ptr(), p.dtype) for p in params)
        if key != self._step_key:
            with torch.no_grad():
                self._step_weights = [
                    (torch.cat([getattr(self.lstm, f"weight_ih_l{k}"), getattr(self.lstm, f"weight_hh_l{k}")], 1),
                     getattr(self.lstm, f"bias_ih_l{k}") + getattr(self.lstm, f"bias_hh_l{k}"))
                    for k in range(self.lstm.num_layers)
                ]
            self._step_key = key
        return self._step_weights

    def _cell_step(self, inp: torch.Tensor, state: Optional[LSTMState]) -> tuple[torch.Tensor, LSTMState]:
        """One time step of the stacked LSTM (PyTorch's gate order i, f, g, o)."""
        h0, c0 = self._state_or_zeros(state, inp)
        hs, cs = [], []
        x = inp
        for k, (w, bias) in enumerate(self._packed()):
            x, c = _lstm_update(torch.addmm(bias, torch.cat([x, h0[k]], 1), w.t()), c0[k])
            hs.append(x)
            cs.append(c)
        return x, (torch.stack(hs), torch.stack(cs))

    def _state_or_zeros(self, state: Optional[LSTMState], like: torch.Tensor) -> LSTMState:
        """(h, c), each (layers, B, H), in `like`'s dtype: `state`, or zeros without one."""
        if state is None:
            zeros = like.new_zeros(self.lstm.num_layers, like.shape[0], self.lstm.hidden_size)
            return zeros, zeros
        return state[0].to(like.dtype), state[1].to(like.dtype)
