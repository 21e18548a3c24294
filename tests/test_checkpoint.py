"""The checkpoint format: shipped-model names, weights-only export (bf16 back to float32),
and the shipped models themselves (config, skeleton, finite generation)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from graphmoglow import checkpoint as ck
from graphmoglow.errors import GraphMoGlowError
from graphmoglow.reconstruction.chosen import BASELINE_PARAMS
from graphmoglow.sampling import generate

from gen_fixtures import tiny_model, write_checkpoint

SHIPPED = {"stmg-bandai2": "stmg", "mg-bandai2": "mg"}


def test_names_resolve_to_shipped_files_and_paths_stay_paths(tmp_path, monkeypatch):
    model, _ = tiny_model("mg")
    write_checkpoint(tmp_path / "tiny-x.pt", model)
    monkeypatch.setattr(ck, "SHIPPED_DIR", tmp_path)
    assert ck.resolve_checkpoint("tiny-x") == tmp_path / "tiny-x.pt"
    assert ck.shipped_models() == ["tiny-x"]
    loaded, info = ck.load_checkpoint("tiny-x")
    assert info["path"] == str(tmp_path / "tiny-x.pt")
    assert ck.resolve_checkpoint("some/dir/run.pt") == ck.Path("some/dir/run.pt")  # a path is never looked up
    with pytest.raises(GraphMoGlowError, match="no shipped model of that name.*tiny-x"):
        ck.resolve_checkpoint("nonesuch")


def test_export_weights_is_small_and_loads_back_to_float32(tmp_path):
    model, data = tiny_model("stmg")
    write_checkpoint(tmp_path / "full.pt", model)
    meta = ck.export_weights(tmp_path / "full.pt", tmp_path / "ship.pt", torch.bfloat16)
    raw = torch.load(tmp_path / "ship.pt", weights_only=True)
    assert raw["optimizer"] is None and raw["rng"] is None and meta["weights_dtype"].startswith("bfloat16")
    low = {k for k in raw["model"] if ck.SHIPPED_LOW_PRECISION in k}
    assert low and all(raw["model"][k].dtype == torch.bfloat16 for k in low if raw["model"][k].is_floating_point())
    # the standardisation, ActNorm and the 1x1 convolutions cannot be rounded: float32
    assert all(v.dtype == torch.float32 for k, v in raw["model"].items() if k not in low and v.is_floating_point())
    shipped, _ = ck.load_checkpoint(tmp_path / "ship.pt")
    assert all(p.dtype == torch.float32 for p in shipped.parameters())
    x = torch.from_numpy(data[:2])
    with torch.no_grad():
        a, b = model.log_prob(x), shipped.log_prob(x)
    assert torch.allclose(a, b, rtol=1e-2, atol=0.05 * float(a.abs().mean()))
    assert ck.export_weights(tmp_path / "full.pt", tmp_path / "s2.pt", inference={"mask_fill": "zero"})
    assert ck.load_checkpoint(tmp_path / "s2.pt")[0].config.mask_fill == "zero"
    with pytest.raises(GraphMoGlowError, match="only mask_fill"):
        ck.export_weights(tmp_path / "full.pt", tmp_path / "s3.pt", inference={"hidden": 3})


def test_map_settings_travel_with_an_exported_checkpoint(tmp_path):
    from graphmoglow.reconstruction.chosen import MAP_SETTINGS
    from graphmoglow.reconstruction.map_config import check_map_settings, chosen_map_config

    model, _ = tiny_model("mg")
    write_checkpoint(tmp_path / "full.pt", model)
    plain, info = ck.load_checkpoint(tmp_path / "full.pt")
    assert info["map_settings"] is None and chosen_map_config(plain, info).steps == MAP_SETTINGS["mg"]["steps"]
    chosen = {"steps": 7, "lr": 0.2, "anchor": 1.0, "anchor_metric": "gaussian"}
    ck.export_weights(tmp_path / "full.pt", tmp_path / "ship.pt", map_settings=chosen)
    shipped, info = ck.load_checkpoint(tmp_path / "ship.pt")
    assert info["map_settings"] == chosen and not hasattr(shipped, "map_settings")  # in the info, not on the model
    cfg = chosen_map_config(shipped, info, lr=None, anchor=0.5)  # the checkpoint's choice, overrides on top
    assert (cfg.steps, cfg.lr, cfg.anchor, cfg.anchor_metric, cfg.bone) == (7, 0.2, 0.5, "gaussian", 0.0)
    ck.export_weights(tmp_path / "ship.pt", tmp_path / "again.pt")  # a re-export keeps them
    assert ck.load_checkpoint(tmp_path / "again.pt")[1]["map_settings"] == chosen
    for bad, match in (({"bf16": True}, "not bf16"), ({"steps": [3]}, "flat dict")):  # what the format checks
        with pytest.raises(GraphMoGlowError, match=match):
            ck.export_weights(tmp_path / "full.pt", tmp_path / "bad.pt", map_settings=bad)
    assert not (tmp_path / "bad.pt").exists()
    for bad, match in (({"stepz": 3}, "map_settings"), ({"anchor_metric": "l1"}, "anchor metric"),
                       ({"bf16": True}, "not bf16")):  # what map checks, before shipping and where they are used
        with pytest.raises(GraphMoGlowError, match=match):
            check_map_settings(bad)
    ck.export_weights(tmp_path / "full.pt", tmp_path / "odd.pt", map_settings={"anchor_metric": "l1"})
    odd, odd_info = ck.load_checkpoint(tmp_path / "odd.pt")
    with pytest.raises(GraphMoGlowError, match="odd.pt: checkpoint's map_settings are not usable.*anchor metric"):
        chosen_map_config(odd, odd_info)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_model_loads_and_generates(name):
    if name not in ck.shipped_models():
        pytest.fail(f"shipped model {name} is missing from {ck.SHIPPED_DIR}")
    path = ck.resolve_checkpoint(name)
    raw = torch.load(path, weights_only=True, map_location="cpu")
    weights = sum(t.numel() * t.element_size() for t in raw["model"].values())
    start = sum(t.numel() * t.element_size() for t in raw["map_start"]["arrays"].values())
    # the weights within 10 MB; the map start (models/README.md) its joint Gaussians' float32 window
    # covariances (upper triangles: one, or the style mixture's eight) and 1 MB more, so that
    # reconstruct needs no training data
    means = [t for k, t in raw["map_start"]["arrays"].items() if k.endswith("window_mean")]
    covariances = sum(4 * t.numel() * (t.numel() + 1) // 2 for t in means)
    assert raw["map_start"]["name"] in ("joint_gaussian", "style_gaussian") and len(raw["data"]["bone_length_cm"]) == 20
    assert 1 <= len(means) <= 8 and weights <= 10 * 2**20 and start <= covariances + 2**20
    if raw["map_start"]["name"] == "style_gaussian":  # the mixture's rule is the chosen one (re-shipped when chosen)
        chosen = BASELINE_PARAMS["style_gaussian"]
        carried = {key: float(raw["map_start"]["arrays"][key]) for key in ("margin", "floor")}
        assert carried == {"margin": chosen["margin"], "floor": chosen["floor"]}
    # style experts (models/README.md): int8 deltas, one byte per weight and a float32 scale per row, for
    # styles of the mixture start; the whole file then within 96 MiB
    experts, packed = raw.get("style_experts"), 0
    if experts is not None:
        groups = bytes(raw["map_start"]["arrays"]["groups"].numpy()).decode().split("\n")
        assert experts["format"] == "style-experts-int8" and experts["groups"] == groups
        assert set(experts["styles"]) <= set(groups)
        n_weights = sum(t.numel() for t in raw["model"].values() if t.is_floating_point())
        for deltas in experts["styles"].values():
            assert all(d["q"].dtype == torch.int8 for d in deltas.values())
            size = sum(d["q"].numel() + 4 * d["scale"].numel() for d in deltas.values())
            assert size <= 1.02 * n_weights
            packed += size
    assert path.stat().st_size <= min(weights + start + packed + 2**20, 96 * 2**20)
    model, info = ck.load_checkpoint(name)
    assert info["map_start"] is not None and info["map_settings"]["steps"] > 0
    assert model.config.model == SHIPPED[name] and model.skeleton.name == "bandai21"
    assert info["data"]["fps"] == 20 and info["step"] > 0
    rng = np.random.default_rng(0)
    h = model.history
    seeds = np.zeros((2, h, model.dim), np.float32)
    seeds[..., : model.pose_dim] = model.mean[: model.pose_dim].numpy() + rng.normal(0, 0.1, (2, h, model.pose_dim))
    controls = np.tile(np.array([0.0, 6.0, 0.0], np.float32), (2, 30, 1))  # walking forward, 6 cm/frame
    out = generate(model, seeds, controls, 30, seed=1)
    assert np.isfinite(out["clips"]).all()
