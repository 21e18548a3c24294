"""Style experts (`reconstruction.experts`): int8 deltas that rebuild a fine-tuned flow, `map`
run per picked style with that style's flow, and a checkpoint that carries them through
``graphmoglow reconstruct``."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from graphmoglow import skeleton as sk
from graphmoglow.errors import GraphMoGlowError
from graphmoglow.reconstruction.experts import (StyleExperts, fill_by_style, gate_styles, interior_styles,
                                                pack_experts, picked_styles)

from gen_fixtures import tiny_model


def _tuned(model, seed: int, size: float = 0.05) -> dict:
    """A state of `model`'s shape with every floating tensor nudged, as a fine-tune leaves it."""
    gen = torch.Generator().manual_seed(seed)
    return {k: (v + size * torch.randn(v.shape, generator=gen) if v.is_floating_point() and k not in ("mean", "std")
                else v.clone()) for k, v in model.state_dict().items()}


def test_a_packed_expert_rebuilds_its_weights_within_half_a_step_and_leaves_the_model_alone():
    model, _ = tiny_model("mg")
    base = {k: v.clone() for k, v in model.state_dict().items()}
    tuned = _tuned(model, 1)
    entry = pack_experts(base, {"a": tuned}, ["a", "b"])
    experts = StyleExperts(model, entry)
    flow = experts.flow("a")
    assert experts.flow("b") is model and experts.flow(None) is model and experts.flow("a") is flow
    for k, v in flow.state_dict().items():
        if k in entry["styles"]["a"]:
            step = entry["styles"]["a"][k]["scale"].max()
            assert (v - tuned[k]).abs().max() <= step / 2 + 1e-6, k
        else:
            assert torch.equal(v, base[k]), k  # unchanged tensors are not stored
        assert torch.equal(model.state_dict()[k], base[k])
    assert any(q["q"].dtype == torch.int8 for q in entry["styles"]["a"].values())
    # a model that is not the one the experts were packed from gives another flow, not the expert
    x = torch.from_numpy(tiny_model("mg")[1][:2])
    assert not torch.allclose(flow.log_prob(x), model.log_prob(x))


def test_experts_of_another_config_or_style_are_refused():
    model, _ = tiny_model("mg")
    base = model.state_dict()
    other, _ = tiny_model("mg", lstm_layers=2)
    with pytest.raises(GraphMoGlowError, match="another model config|lacks"):
        pack_experts(base, {"a": other.state_dict()}, ["a"])
    with pytest.raises(GraphMoGlowError, match="not one of the mixture's styles"):
        pack_experts(base, {"z": _tuned(model, 1)}, ["a"])
    entry = pack_experts(other.state_dict(), {"a": _tuned(other, 2)}, ["a"])
    with pytest.raises(GraphMoGlowError, match="does not fit the flow"):
        StyleExperts(model, entry, "ship.pt")
    with pytest.raises(GraphMoGlowError, match="not a style-experts"):
        StyleExperts(model, {"format": "something else"})
    bad = pack_experts(base, {"a": _tuned(model, 3)}, ["a"])
    next(iter(bad["styles"]["a"].values()))["scale"][0] = float("nan")
    with pytest.raises(GraphMoGlowError, match="NaN"):
        StyleExperts(model, bad)


def test_each_take_is_filled_by_its_styles_flow_and_the_rest_by_the_model():
    from graphmoglow.masks import protocol_mask
    from graphmoglow.reconstruction import MapConfig, map_impute, reconstruct

    model, data = tiny_model("mg")
    experts = StyleExperts(model, pack_experts(model.state_dict(), {"a": _tuned(model, 1, 0.2)}, ["a", "b"]))
    clips = data[:5].astype(np.float32)
    hidden = protocol_mask("right_arm", sk.BANDAI21, 5, clips.shape[1], model.history, "gap0.25", 20.0, 0)
    start = np.where(np.repeat(hidden, 3, axis=-1).any(-1, keepdims=True), clips.mean(axis=1, keepdims=True), clips)
    start[..., 63:] = clips[..., 63:]
    cfg = MapConfig(steps=4)
    styles = ["a", None, "b", "a", None]
    out = reconstruct(model, clips, hidden, "map", start=start, map_config=cfg, experts=experts, styles=styles)
    by_a, _ = map_impute(experts.flow("a"), clips[[0, 3]], hidden[[0, 3]], start[[0, 3]], cfg)
    by_model, _ = map_impute(model, clips[[1, 2, 4]], hidden[[1, 2, 4]], start[[1, 2, 4]], cfg)
    assert np.array_equal(out[[0, 3]], by_a) and np.array_equal(out[[1, 2, 4]], by_model)
    plain = reconstruct(model, clips, hidden, "map", start=start, map_config=cfg)
    assert not np.allclose(plain[[0, 3]], out[[0, 3]])  # the expert's fill is not the model's
    edge = protocol_mask("right_arm", sk.BANDAI21, 5, clips.shape[1], model.history, "paper", 20.0, 0)
    assert np.array_equal(reconstruct(model, clips, edge, "map", start=start, map_config=cfg, experts=experts,
                                      styles=styles),
                          reconstruct(model, clips, edge, "map", start=start, map_config=cfg))  # edges: the model's
    assert interior_styles(styles, edge) == [None] * 5 and interior_styles(styles, hidden) == styles
    with pytest.raises(GraphMoGlowError, match="picked styles"):
        fill_by_style(lambda f, r, p: clips[r], experts, styles[:2], 5)
    with pytest.raises(GraphMoGlowError, match="styles="):
        reconstruct(model, clips, hidden, "map", start=start, map_config=cfg, experts=experts)


def test_the_gate_sends_a_take_to_its_expert_only_where_the_expert_finds_it_likelier():
    from graphmoglow.masks import protocol_mask
    from graphmoglow.reconstruction import MapConfig, map_impute, reconstruct
    from graphmoglow.reconstruction.guard import typicality

    model, data = tiny_model("mg")
    experts = StyleExperts(model, pack_experts(model.state_dict(), {"a": _tuned(model, 1, 0.05),
                                                                   "b": _tuned(model, 2, 0.05)}, ["a", "b", "c"]))
    clips = data[:6].astype(np.float32)
    hidden = protocol_mask("right_arm", sk.BANDAI21, 6, clips.shape[1], model.history, "gap0.25", 20.0, 0)
    start = np.where(np.repeat(hidden, 3, axis=-1).any(-1, keepdims=True), clips.mean(axis=1, keepdims=True), clips)
    start[..., 63:] = clips[..., 63:]
    styles = ["a", "b", "a", None, "c", "b"]
    tau = typicality(model, start, hidden)
    want = np.array([typicality(experts.flow(s), start[[i]], hidden[[i]])[0] - tau[i] if s in ("a", "b") else np.nan
                     for i, s in enumerate(styles)])
    margin = float(np.nanmedian(want))  # some takes pass, some do not
    gated, gain = gate_styles(experts, styles, start, hidden, margin)
    np.testing.assert_allclose(gain, want, rtol=1e-5, atol=1e-6)
    assert gated == [s if np.isfinite(g) and g > margin else None for s, g in zip(styles, want)]
    assert {s for s in gated if s} and gated.count(None) > 2  # both kinds of take
    assert gate_styles(experts, styles, start, hidden, -1e9)[0] == ["a", "b", "a", None, None, "b"]
    # the engine: the gated takes are filled by the model, the others by their expert; it says which
    cfg = MapConfig(steps=3, style_gate="typicality", style_gate_margin=margin)
    extras: dict = {}
    out = reconstruct(model, clips, hidden, "map", start=start, map_config=cfg, experts=experts, styles=styles,
                      extras=extras)
    assert extras["map_filled_by"] == gated and np.array_equal(extras["map_style_gain"], gain, equal_nan=True)
    for i, s in enumerate(gated):
        alone, _ = map_impute(experts.flow(s), clips[[i]], hidden[[i]], start[[i]], cfg)
        np.testing.assert_allclose(out[i], alone[0], atol=1e-5)
    with pytest.raises(GraphMoGlowError, match="style_gate"):
        MapConfig(style_gate="sometimes").validate()
    with pytest.raises(GraphMoGlowError, match="finite"):
        MapConfig(style_gate_margin=float("nan")).validate()


def test_picked_styles_names_the_mixtures_components():
    class Mixture:
        groups = ["a", "b"]
        last_choice = np.array([0, 2, 1])

    assert picked_styles(Mixture()) == [None, "b", "a"]
    assert picked_styles(object()) is None


def _shipped_with_experts(tmp_path, experts: dict):
    """A tiny MG shipped with a style-mixture start (styles a, b) and `experts` {style: state}."""
    from gen_fixtures import write_checkpoint

    from graphmoglow.checkpoint import export_weights, load_checkpoint
    from graphmoglow.io.sequence import save_sequence
    from graphmoglow.reconstruction.starts import fit_baseline

    model, data = tiny_model("mg")
    raw, ship = tmp_path / "raw.pt", tmp_path / "ship.pt"
    write_checkpoint(raw, model)
    names = [f"d_walk_{'ab'[i % 2]}_{i:03d}" for i in range(len(data))]
    filler = fit_baseline("style_gaussian", list(data), {"half_width": 2, "base_half_width": 2, "ridge_cm2": 1e-2,
                                                         "margin": -1e9}, names=names)  # every take gets a style
    export_weights(raw, ship, map_start={"name": "style_gaussian", "arrays": filler.to_arrays(compact=True)})
    shipped, _ = load_checkpoint(ship)
    base = shipped.state_dict()
    states = {s: fn(shipped) for s, fn in experts.items()}
    export_weights(ship, ship, style_experts=pack_experts(base, states, filler.groups))
    src = tmp_path / "in.npz"
    save_sequence(src, data[:4], np.zeros((4, 16, 21), bool), np.zeros((4, 16), bool), np.arange(4),
                  {"skeleton": sk.BANDAI21.to_dict(), "fps": 20.0})
    return ship, src


def test_reconstruct_fills_with_the_carried_experts_and_says_which(tmp_path, capsys):
    from graphmoglow.cli import main
    from graphmoglow.io.sequence import load_sequence

    ship, src = _shipped_with_experts(tmp_path, {"a": lambda m: _tuned(m, 1, 0.2), "b": lambda m: _tuned(m, 2, 0.2)})
    args = ["reconstruct", "--checkpoint", str(ship), "--input", str(src), "--mask", "right_arm", "--gaps", "6:10",
            "--precision", "fp32", "--map-set", "steps=4", "--map-set", "guard=0"]
    assert main(args + ["--out", str(tmp_path / "g.npz")]) == 0  # the chosen gate
    gated = load_sequence(tmp_path / "g.npz").header
    assert gated["map"]["style_gate"] == "typicality" and len(gated["map_filled_by"]) == 4
    assert [f != "model" for f in gated["map_filled_by"]] == [g is not None and g > 0 for g in gated["map_style_gain"]]
    args += ["--map-set", "style_gate=off"]
    said = capsys.readouterr().out
    n_expert = sum(f != "model" for f in gated["map_filled_by"])
    assert f"style experts: {n_expert} of 4 takes filled by their style's expert" in said
    assert ("the gate" in said) == (n_expert < 4)
    assert main(args + ["--out", str(tmp_path / "e.npz")]) == 0
    assert "style experts: 4 of 4 takes" in capsys.readouterr().out
    assert main(args + ["--map-set", "style_experts=false", "--out", str(tmp_path / "p.npz")]) == 0
    with_experts, plain = load_sequence(tmp_path / "e.npz"), load_sequence(tmp_path / "p.npz")
    assert set(with_experts.header["map_styles"]) <= {"a", "b"} and with_experts.header["map_style_experts"] == ["a", "b"]
    assert with_experts.header["map_filled_by"] == with_experts.header["map_styles"]  # no gate: every pick fills
    assert plain.header["map_style_experts"] == []
    assert not np.allclose(with_experts.clips, plain.clips)
    # experts equal to the flow fill exactly as the flow does
    same, src = _shipped_with_experts(tmp_path, {"a": lambda m: m.state_dict()})
    assert main(args[:2] + [str(same)] + args[3:] + ["--out", str(tmp_path / "s.npz")]) == 0
    assert np.array_equal(load_sequence(tmp_path / "s.npz").clips, plain.clips)


def test_a_checkpoint_whose_experts_do_not_fit_is_one_line_and_exit_2(tmp_path, capsys):
    from graphmoglow.cli import main

    other, _ = tiny_model("mg", lstm_layers=2)
    ship, src = _shipped_with_experts(tmp_path, {"a": lambda m: _tuned(m, 1)})
    ckpt = torch.load(ship, weights_only=False)
    ckpt["style_experts"] = pack_experts(other.state_dict(), {"a": _tuned(other, 2)}, ["a", "b"])
    torch.save(ckpt, ship)
    out = tmp_path / "out.npz"
    assert main(["reconstruct", "--checkpoint", str(ship), "--input", str(src), "--mask", "right_arm",
                 "--precision", "fp32", "--map-set", "steps=2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "does not fit the flow" in err and len(err.splitlines()) == 1 and not out.exists()
