"""Two forked processes that score a batch's two time directions for `map`, one each.

Where it sits: `map_optimise` hands one to `map_objective.build_objective` when a job of a few
takes runs its directions side by side (`map_optimise.directions_side_by_side`) on a CPU where
the OS forks; elsewhere a thread pool does the same job.  Threads share Python's lock over the
many small calls of an iteration; processes do not, and they swap only the iterate and the
gradient (a few tens of kB a step).

`start(fns)` forks one process per direction after the batch's objective is built, so each
inherits its direction's function (model, crop, cached head) without pickling; the function
maps an iterate to the direction's value and gradient.  Each step, `__call__` sends the iterate
to every process and gathers their answers.  `close()` ends the processes (also at `start`'s next
batch and when the job ends).
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Any, Callable

import numpy as np
import torch

from ..errors import GraphMoGlowError


def forks_here(model: Any) -> bool:
    """Whether `map` may fork for `model`: the OS forks and the model's tensors are on the CPU."""
    return "fork" in mp.get_all_start_methods() and model.mean.device.type == "cpu"


def _serve(conn: Any, fn: Callable[[torch.Tensor, bool], tuple[torch.Tensor, Any]]) -> None:
    """A forked process's loop: (iterate, grad) in, (value, gradient or None) out, until None."""
    torch.set_num_threads(1)  # before any kernel: OpenMP is not entered after a fork
    while (job := conn.recv()) is not None:
        try:
            value, grad = fn(torch.from_numpy(job[0]), job[1])
            conn.send((value.numpy(), None if grad is None else grad.numpy()))
        except Exception as exc:  # reported by the parent, which stops the job
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class SideProcesses:
    """One forked process per time direction of the current batch."""

    def __init__(self) -> None:
        self._procs: list[tuple[Any, Any]] = []

    def start(self, fns: list[Callable[[torch.Tensor, bool], tuple[torch.Tensor, Any]]]) -> None:
        """Fork one process per function (each inherits its function as it stands now)."""
        self.close()
        ctx = mp.get_context("fork")
        for fn in fns:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(child, fn), daemon=True)
            proc.start()
            child.close()
            self._procs.append((proc, parent))

    def __call__(self, p: torch.Tensor, grad: bool) -> list[tuple[torch.Tensor, Any]]:
        """Every direction's (value (B,), gradient like `p` or None) at the iterate `p`."""
        x = p.detach().cpu().numpy()
        for _, conn in self._procs:
            conn.send((x, grad))
        out = []
        for _, conn in self._procs:
            value, g = conn.recv()
            if isinstance(value, str):
                raise GraphMoGlowError(f"map: a direction's process failed: {g}")
            out.append((torch.from_numpy(np.asarray(value)).to(p.device),
                        None if g is None else torch.from_numpy(g).to(p.device)))
        return out

    def close(self) -> None:
        """End every process (they are daemons too: they never outlive the job's process)."""
        for proc, conn in self._procs:
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
            conn.close()
        self._procs = []

    def shutdown(self, cancel_futures: bool = False) -> None:
        """`close`, under an executor's name (`map_optimise` ends either kind of pool alike)."""
        self.close()
