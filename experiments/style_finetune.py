"""Round 24: how much would an MG that knows the take's style fill better?  An upper bound.

Issue 22's last untried lever was an MG conditioned on the style the mixture picks.  Its most a
style could give is bounded here by a flow *specialised* to one style, used on that style's takes
with the style known (an oracle pick):

- ``train KEY OUT MINUTES``: fine-tune the shipped MG (its model config, lr 1e-4 cosine to 1e-5,
  batch 16, 80-frame windows, mirror and reversal augmentation, best checkpoint by validation
  NLL) for MINUTES on the training clips whose name contains KEY, validated on the validation
  clips whose name contains KEY; KEY "" trains on every clip, the control that separates what the
  style gives from what more training gives.
- ``eval KEY OUT NAME=CKPT,...``: `map` (the shipped MG's chosen settings, its carried start,
  unguarded, one batch) with each checkpoint's weights (``shipped`` = the shipped weights) on
  every validation window of the clips whose name contains KEY, seed-1 masks; writes the error
  (cm) per setting and weights.

    OMP_NUM_THREADS=1 python experiments/style_finetune.py train _active_ out/r24/ft_active 20
    OMP_NUM_THREADS=1 python experiments/style_finetune.py train "" out/r24/ft_all 20
    OMP_NUM_THREADS=1 python experiments/style_finetune.py eval _active_ docs/results/style_finetune_val_active_round24.json \
        shipped=shipped,active=out/r24/ft_active/best.pt,all=out/r24/ft_all/best.pt

``train "" OUT MINUTES --fit-split val`` fine-tunes on the validation clips themselves: how much
better a flow fills takes it was trained on bounds what more data of the same kind could give
(a diagnostic; such weights are never a model).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from out_of_content import _per_window  # noqa: E402

import graphmoglow.data as data_module  # noqa: E402
from graphmoglow.atomic import save_json  # noqa: E402
from graphmoglow.checkpoint import load_checkpoint  # noqa: E402
from graphmoglow.config import resolve_config  # noqa: E402
from graphmoglow.masks import protocol_mask  # noqa: E402
from graphmoglow.precision import cpu_name, resolve_precision  # noqa: E402
from graphmoglow.reconstruction import chosen_map_config, fill_start, map_impute  # noqa: E402
from graphmoglow.reconstruction.starts import baseline_from_carried  # noqa: E402
from graphmoglow.train import train  # noqa: E402

SHIPPED = "models/mg-bandai2.pt"
ONLY = "only:"  # an `exclude` value that keeps, instead, the clips whose name contains what follows


def _keep_only() -> None:
    """`PreparedData.kept_clips` with ``exclude="only:KEY"`` keeping just the clips named with KEY."""
    plain = data_module.PreparedData.kept_clips

    def kept(self, split: str, exclude: str = "") -> np.ndarray:
        if exclude.startswith(ONLY):
            return np.array([exclude[len(ONLY):] in str(n) for n in self.split(split)["clip_names"]], dtype=bool)
        return plain(self, split, exclude)

    data_module.PreparedData.kept_clips = kept


def _fit_on(split: str) -> None:
    """`PreparedData.window_dataset` serving `split`'s windows where training asks for "train"."""
    plain = data_module.PreparedData.window_dataset

    def windows(self, which: str, window: int | None = None, exclude: str = ""):
        return plain(self, split if which == "train" else which, window, exclude)

    data_module.PreparedData.window_dataset = windows


def train_style(a: argparse.Namespace) -> int:
    _keep_only()
    if a.fit_split != "train":
        _fit_on(a.fit_split)
    ckpt = torch.load(SHIPPED, map_location="cpu", weights_only=False)
    sets = [f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in ckpt["model_config"].items()
            if v is not None and k != "model"]
    sets += ["train.lr=1e-4", f"train.init={SHIPPED}", f"train.time_budget_min={a.minutes}", "train.eval_every=250",
             "train.ckpt_every=100", "train.precision=auto", "train.final_window=0", "train.window=80",
             "train.batch_size=16", "train.lr_floor=1e-5", "train.warmup=50"]
    if a.key:
        sets.append(f"train.exclude={ONLY}{a.key}")
    sets += a.set
    mc, tc = resolve_config("mg", "long", None, sets)
    result = train(mc, tc, a.data, a.out, resume=(Path(a.out) / "last.pt").exists(), progress=False)
    print(json.dumps(result))
    return 0


def eval_style(a: argparse.Namespace) -> int:
    data = data_module.load_prepared(a.data)
    s = data.split("val")
    names = [str(n) for n in s["clip_names"]]
    sel = np.array([a.key in names[c] for c in s["window_clip"]])
    w = data.windows("val").astype(np.float32)[sel][:: a.every]
    variants = dict(v.split("=", 1) for v in a.variants.split(","))
    bf16 = resolve_precision("auto", "cpu") == "bf16"
    model, info = load_checkpoint(SHIPPED)
    shipped = {k: v.clone() for k, v in model.state_dict().items()}
    states = {name: shipped if path == "shipped" else torch.load(path, map_location="cpu", weights_only=False)["model"]
              for name, path in variants.items()}  # each read once, not per setting
    cfg = chosen_map_config(model, info, bf16=bf16 or None, workers=1)
    metric = cfg.anchor_metric if cfg.uses_precision else None
    start_filler = baseline_from_carried(info["map_start"])
    result = {"command": " ".join(["python", *sys.argv]), "cpu": cpu_name(), "precision": "bf16" if bf16 else "fp32",
              "split": "val", "key": a.key, "every": a.every, "windows": int(len(w)), "variants": variants, "rows": []}
    for kind in a.kinds.split(","):
        for joints in a.joints.split(","):
            hidden = protocol_mask(joints, data.skeleton, len(w), w.shape[1], model.history, kind, data.fps, 1)
            start, prec = fill_start(start_filler, w, hidden, metric)
            row = {"kind": kind, "joints": joints, "start_cm": float(_per_window(start, w, hidden).mean())}
            for name, state in states.items():
                model.load_state_dict(state)
                model.eval()
                model.set_bf16(bf16)
                t0 = time.perf_counter()
                filled, _ = map_impute(model, w, hidden, start, cfg, start_precision=prec)
                row[name] = float(_per_window(filled, w, hidden).mean())
                row[f"{name}_s"] = round(time.perf_counter() - t0, 1)
            result["rows"].append(row)
            print(json.dumps(row), flush=True)
            save_json(Path(a.out), result)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="prepared/bandai")
    sub = ap.add_subparsers(dest="what", required=True)
    t = sub.add_parser("train")
    t.add_argument("key")
    t.add_argument("out")
    t.add_argument("minutes", type=float)
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a further config setting (round 27: train.time_scale=0.2)")
    t.add_argument("--fit-split", default="train", choices=("train", "val"),
                   help="val: fine-tune on the validation clips themselves (an in-sample diagnostic, never a model)")
    e = sub.add_parser("eval")
    e.add_argument("key")
    e.add_argument("out")
    e.add_argument("variants", help="NAME=CHECKPOINT,... (shipped = the shipped weights)")
    e.add_argument("--kinds", default="gap0.5,gap1")
    e.add_argument("--joints", default="right_arm,right_arm+left_leg,left_leg")
    e.add_argument("--every", type=int, default=1, help="every k-th of the selected windows")
    a = ap.parse_args()
    return train_style(a) if a.what == "train" else eval_style(a)


if __name__ == "__main__":
    sys.exit(main())
