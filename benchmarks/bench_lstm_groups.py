"""Why a batch split by style costs `map` time: one LSTM, forward and backward, on a batch of takes
as one call and as eight groups, in float32, under bfloat16 autocast, with weights cast to
bfloat16 once, and as a hand-written LSTM with per-take (gathered) weights -- the shipped MG's
coupling sizes (input 700, hidden 128, 2 layers), 40 frames, frozen weights, one process.

    OMP_NUM_THREADS=1 python benchmarks/bench_lstm_groups.py

Each figure: the median of `--repeats` timings of `--calls` calls (seconds per call).  The last line
is JSON.  Round 27 read from it that the experts' slowdown is the groups' float32, not the split.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from graphmoglow.precision import cpu_name


def grouped_lstm(x: torch.Tensor, group: torch.Tensor, weights: list[torch.Tensor], hidden: int) -> torch.Tensor:
    """A 2-layer LSTM whose weights differ per take: `weights` per layer (W_ih, W_hh, b) stacked over
    groups, gathered by `group`; PyTorch's gate order i, f, g, o."""
    b, t, _ = x.shape
    inp = x
    for w_ih, w_hh, bias in weights:
        gates_in = torch.bmm(inp, w_ih[group].transpose(1, 2)) + bias[group][:, None]
        w_h = w_hh[group].transpose(1, 2)
        h, c, outs = x.new_zeros(b, 1, hidden), x.new_zeros(b, hidden), []
        for k in range(t):
            i, f, g, o = (gates_in[:, k] + torch.bmm(h, w_h)[:, 0]).chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            out = torch.sigmoid(o) * torch.tanh(c)
            outs.append(out)
            h = out[:, None]
        inp = torch.stack(outs, dim=1)
    return inp


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--takes", type=int, default=58)
    p.add_argument("--groups", type=int, default=8)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--calls", type=int, default=5)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    torch.manual_seed(0)
    n_in, hidden = 700, 128
    lstm = torch.nn.LSTM(n_in, hidden, 2, batch_first=True)
    for q in lstm.parameters():
        q.requires_grad_(False)
    cast = [w.to(torch.bfloat16) for w in lstm._flat_weights]
    group = torch.arange(a.takes) % a.groups
    rows = [group == g for g in range(a.groups)]
    stacked = [(torch.randn(a.groups, 4 * hidden, k) * 0.05, torch.randn(a.groups, 4 * hidden, hidden) * 0.05,
                torch.zeros(a.groups, 4 * hidden)) for k in (n_in, hidden)]
    x = torch.randn(a.takes, a.frames, n_in, requires_grad=True)

    def fp32(xx):
        return lstm(xx)[0]

    def precast(xx):
        z = xx.new_zeros(2, xx.shape[0], hidden, dtype=torch.bfloat16)
        return torch.lstm(xx.to(torch.bfloat16), (z, z), cast, True, 2, 0.0, False, False, True)[0]

    def timed(fn, autocast: bool) -> float:
        def once():
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
                y = fn()
            y.float().sum().backward()
        once()
        walls = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            for _ in range(a.calls):
                once()
            walls.append((time.perf_counter() - t0) / a.calls)
        return float(sorted(walls)[len(walls) // 2])

    result = {}
    for name, f, auto in (("fp32", fp32, False), ("bf16_autocast", fp32, True), ("bf16_cast_once", precast, False)):
        result[f"{name}_one_batch_s"] = round(timed(lambda: f(x), auto), 5)
        result[f"{name}_{a.groups}_groups_s"] = round(timed(lambda: torch.cat([f(x[r]) for r in rows]), auto), 5)
    result["grouped_weights_python_s"] = round(timed(lambda: grouped_lstm(x, group, stacked, hidden), False), 5)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        auto_out = lstm(x[:4])[0]
    result["cast_once_equals_autocast"] = bool(torch.equal(auto_out, precast(x[:4])))
    for k, v in result.items():
        print(f"{k:32s} {v}")
    print(json.dumps({"benchmark": "lstm_groups", "cpu": cpu_name(), "takes": a.takes, "groups": a.groups,
                      "frames": a.frames, **result}))


if __name__ == "__main__":
    main()
