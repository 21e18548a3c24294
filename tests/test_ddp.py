"""DDP: one step with 2 CPU processes (gloo) equals the single-process step on the same
global batch, including ActNorm's init on the global batch by rank 0 and its broadcast."""

from __future__ import annotations

import os

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from graphmoglow import skeleton as sk
from graphmoglow.models import ModelConfig, build_model
from graphmoglow.config import TrainConfig
from graphmoglow.train import broadcast_module, make_optimizer, train_step

SKEL = sk.get("bandai21")
D = SKEL.pose_dim + 3
B = 4


def _setup(seed: int):
    rng = np.random.default_rng(3)
    batch = torch.from_numpy(np.cumsum(rng.normal(size=(B, 8, D)), axis=1).astype(np.float32))
    torch.manual_seed(seed)
    # history_dropout off: the dropout draws are per process, so they would differ.
    cfg = ModelConfig(model="stmg", flow_steps=2, hidden=8, history=4, gcn_features=3, stgcn_features=3,
                      stgcn_layers=1, temporal_kernel=3, history_dropout=0.0)
    model = build_model(cfg, SKEL, batch.reshape(-1, D).mean(0).numpy(), batch.reshape(-1, D).std(0).numpy())
    tc = TrainConfig(batch_size=B, warmup=1)
    return model, tc, batch


def _worker(rank: int, world: int, port: int, out: str):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    torch.set_num_threads(1)
    model, tc, batch = _setup(seed=100 + rank)  # different init per rank: broadcast must fix it
    if rank == 0:
        model.data_init(batch)  # ActNorm from the *global* batch, once
    broadcast_module(model)
    ddp = torch.nn.parallel.DistributedDataParallel(model)
    opt, sched = make_optimizer(model, tc)
    local = batch[rank * (B // world) : (rank + 1) * (B // world)]
    train_step(model, ddp, opt, sched, local, tc)
    if rank == 0:
        grads = {n: p.grad for n, p in model.named_parameters()}
        torch.save({"state": model.state_dict(), "grads": grads}, out)
    dist.destroy_process_group()


def test_ddp_step_equals_single_process_step(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = str(tmp_path / "ddp.pt")
    mp.spawn(_worker, args=(2, port, out), nprocs=2, join=True)
    model, tc, batch = _setup(seed=100)
    model.data_init(batch)
    opt, sched = make_optimizer(model, tc)
    train_step(model, model, opt, sched, batch, tc)
    saved = torch.load(out, weights_only=True)
    ddp_state = saved["state"]
    # The averaged gradients agree to float32 round-off...
    for n, p in model.named_parameters():
        assert torch.allclose(saved["grads"][n], p.grad, rtol=1e-4, atol=1e-7), n
    # ...and so do the parameters after Adam's step wherever the gradient is not ~0 (Adam's
    # first step is lr * g / |g|, which turns round-off in a ~0 gradient into +-lr).
    moved = 0
    for n, v in model.state_dict().items():
        g = dict(model.named_parameters())[n].grad if n in dict(model.named_parameters()) else None
        sure = torch.ones_like(v, dtype=torch.bool) if g is None else g.abs() > 1e-5
        assert torch.allclose(ddp_state[n][sure], v[sure], rtol=1e-5, atol=1e-6), n
    # ...and the step did change the parameters (the comparison is not vacuous).
    fresh, _, _ = _setup(seed=100)
    fresh.data_init(batch)
    for k, v in fresh.state_dict().items():
        moved += int(not torch.allclose(v, ddp_state[k]))
    assert moved > 0


def _train_worker(rank: int, world: int, port: int, data: str, out: str):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    from graphmoglow.config import resolve_config
    from graphmoglow.train import train

    mc, tc = resolve_config("stmg", "tiny", sets=["history_dropout=0"], steps=3)
    train(mc, tc, data, out, device="cpu", progress=False)
    dist.destroy_process_group()


def test_ddp_through_train_equals_single_process_run(tmp_path):
    # train() itself under RANK / WORLD_SIZE (as torchrun sets them): 2 gloo processes on
    # halves of each global batch reproduce the single-process run on the global batch.
    import csv
    import socket

    from test_train import make_prepared

    from graphmoglow.config import resolve_config
    from graphmoglow.train import train

    data = str(make_prepared(tmp_path / "data"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_train_worker, args=(2, port, data, str(tmp_path / "ddp")), nprocs=2, join=True)
    mc, tc = resolve_config("stmg", "tiny", sets=["history_dropout=0"], steps=3)
    train(mc, tc, data, tmp_path / "single", device="cpu", progress=False)

    def losses(run):
        with open(run / "log.csv", newline="") as f:
            return [(float(r["train_nll"]), r["val_nll"]) for r in csv.DictReader(f)]

    a, b = losses(tmp_path / "ddp"), losses(tmp_path / "single")
    assert len(a) == len(b) == 3
    for (la, va), (lb, vb) in zip(a, b):
        assert abs(la - lb) < 1e-4 * max(1.0, abs(lb))
        assert (va == "") == (vb == "") and (va == "" or abs(float(va) - float(vb)) < 1e-4)
    sa = torch.load(tmp_path / "ddp" / "last.pt", weights_only=True)["model"]
    sb = torch.load(tmp_path / "single" / "last.pt", weights_only=True)["model"]
    entries = agree = 0
    for k in sb:
        close = torch.isclose(sa[k].float(), sb[k].float(), rtol=1e-4, atol=1e-5)
        entries, agree = entries + close.numel(), agree + int(close.sum())
        # Adam turns round-off in a ~0 gradient into +-lr per step: at most 2 * lr * steps apart.
        assert float((sa[k].float() - sb[k].float()).abs().max()) <= 2 * tc.lr * tc.steps + 1e-6, k
    assert agree / entries > 0.99
