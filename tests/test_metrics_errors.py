"""Hidden-marker error, diversity and the dataset NLL helper on constructed inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from graphmoglow.errors import GraphMoGlowError
from graphmoglow.metrics import dataset_nll, diversity, hidden_marker_error
from graphmoglow.skeleton import BANDAI21

M = BANDAI21.n_joints
D = 3 * M + 3


def test_hidden_marker_error_only_counts_hidden(rng):
    truth = rng.normal(size=(2, 5, D))
    pred = truth.copy()
    mask = np.zeros((2, 5, M), bool)
    mask[0, 1, 18] = mask[1, 3, 3] = True
    pred[0, 1, 3 * 18 : 3 * 18 + 3] += [3.0, 4.0, 0.0]  # 5 cm off
    pred[1, 3, 9:12] += [0.0, 0.0, 1.0]  # 1 cm off
    pred[0, 0, :] += 100.0  # visible frame: must not count
    res = hidden_marker_error(pred, truth, mask, BANDAI21)
    assert res["mean_cm"] == pytest.approx(3.0)
    assert res["n_entries"] == 2
    assert res["per_joint_cm"][BANDAI21.names[18]] == pytest.approx(5.0)
    assert res["per_joint_cm"][BANDAI21.names[3]] == pytest.approx(1.0)
    assert res["per_joint_cm"][BANDAI21.names[0]] is None
    assert hidden_marker_error(pred, truth, np.zeros_like(mask))["mean_cm"] is None
    with pytest.raises(GraphMoGlowError):
        hidden_marker_error(pred, truth, mask[:, :, :5])
    with pytest.raises(GraphMoGlowError):
        hidden_marker_error(pred[:1], truth, mask)


def test_diversity_pairs_within_seed(rng):
    base = rng.normal(size=(1, 6, D))
    clips = np.repeat(base, 4, axis=0)
    pose_shift = np.zeros(D)
    pose_shift[0 : 3 * M : 3] = 2.0  # every joint moved 2 cm along x
    clips[1] += pose_shift
    gen = np.zeros((4, 6), bool)
    gen[:, 2:] = True
    clips[1, :2] += 50.0  # seed frames differ wildly but are not generated
    seed = np.array([0, 0, 1, 2])
    res = diversity(clips, seed, gen)
    assert res["mean_pairwise_cm"] == pytest.approx(2.0)
    assert res["n_groups"] == 1 and res["n_pairs"] == 1
    # three samples: distances 2, 4, 2 -> mean 8/3
    clips3 = np.repeat(base, 3, axis=0)
    clips3[1] += pose_shift
    clips3[2] += 2 * pose_shift
    assert diversity(clips3, np.zeros(3, int))["mean_pairwise_cm"] == pytest.approx(8 / 3)
    assert diversity(clips3, np.arange(3))["mean_pairwise_cm"] is None
    with pytest.raises(GraphMoGlowError):
        diversity(clips3, np.zeros(2, int))


class _GaussianFlow(torch.nn.Module):
    """Stand-in for the model API: every pose channel i.i.d. N(0, 1), history of 2 frames."""

    history = 2

    def log_prob(self, clips: torch.Tensor) -> torch.Tensor:
        pose = clips[:, self.history :, :-3]
        return (-0.5 * pose**2 - 0.5 * math.log(2 * math.pi)).sum(-1)


def test_dataset_nll_units(rng):
    clips = np.zeros((5, 7, D), np.float32)  # log p per dim = -0.5 log(2 pi)
    res = dataset_nll(_GaussianFlow(), clips, batch_size=2)
    per_dim = 0.5 * math.log(2 * math.pi)
    assert res["nats_per_dim"] == pytest.approx(per_dim, rel=1e-6)
    assert res["bits_per_frame"] == pytest.approx(per_dim * 3 * M / math.log(2), rel=1e-6)
    assert res["n_frames"] == 5 * 5
    with pytest.raises(GraphMoGlowError):
        dataset_nll(_GaussianFlow(), clips[:, :2])


def test_dataset_nll_follows_the_model_dtype():
    """A float64 flow scores float64 clips in float64 (not rounded to float32 on the way)."""
    from gen_fixtures import tiny_model

    model, data = tiny_model("mg")
    model = model.double()
    clips = data[:3].astype(np.float64) + 1e-7
    res = dataset_nll(model, clips, batch_size=2)
    with torch.no_grad():
        logp = model.log_prob(torch.from_numpy(clips))
    assert res["nats_per_frame"] == pytest.approx(-float(logp.sum()) / logp.numel(), rel=1e-12, abs=0)
