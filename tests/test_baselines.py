"""Gap-filling baselines: exact on motions they can represent, observed values untouched."""

from __future__ import annotations

import numpy as np
import pytest

from graphmoglow.reconstruction.baselines import BASELINES, PCAFiller, make_filler
from graphmoglow.errors import GraphMoGlowError

M = 6  # small skeletons keep these fast
D = 3 * M + 3


def low_rank_frames(rng: np.random.Generator, n: int, rank: int = 3, noise: float = 0.0) -> np.ndarray:
    """(n, D) frames whose poses lie on a `rank`-dimensional affine subspace (plus noise)."""
    basis = rng.normal(size=(rank, 3 * M)) * 10
    pose = 20 + rng.normal(size=(n, rank)) @ basis + noise * rng.normal(size=(n, 3 * M))
    return np.concatenate([pose, rng.normal(size=(n, 3))], axis=1)


def hidden_error(filled: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    d = np.linalg.norm((filled - truth)[..., : 3 * M].reshape(*mask.shape, 3), axis=-1)
    return float(d[mask].mean())


@pytest.mark.parametrize("name", BASELINES)
def test_observed_values_bit_identical(rng, name):
    train = low_rank_frames(rng, 200)
    clips = low_rank_frames(rng, 2 * 12).reshape(2, 12, D).astype(np.float32)
    mask = rng.random((2, 12, M)) < 0.3
    mask[:, 0] = mask[:, -1] = False  # interpolation needs observations somewhere
    holey = clips.copy()
    holey[..., : 3 * M][np.repeat(mask, 3, axis=-1)] = np.nan  # hidden values must never be read
    filler = make_filler(name).fit(train)
    out = filler.fill(holey, mask)
    assert out.dtype == np.float32 and out.shape == clips.shape
    observed = np.concatenate([np.repeat(~mask, 3, axis=-1), np.ones((2, 12, 3), bool)], axis=-1)
    assert np.array_equal(out[observed].view(np.uint32), clips[observed].view(np.uint32))
    assert np.isfinite(out).all()
    assert not np.shares_memory(out, holey)


def test_linear_interpolation_exact_and_ends_held():
    t = np.arange(10.0)
    clips = np.zeros((1, 10, D))
    clips[0, :, 3:6] = np.stack([2 * t, -t + 1, 0.5 * t], axis=1)  # joint 1 moves linearly
    mask = np.zeros((1, 10, M), bool)
    mask[0, 3:7, 1] = True  # interior gap
    mask[0, 8:, 1] = True  # gap at the end: hold frame 7
    out = make_filler("linear").fill(clips, mask)
    np.testing.assert_allclose(out[0, 3:7, 3:6], clips[0, 3:7, 3:6])
    np.testing.assert_allclose(out[0, 8:, 3:6], np.broadcast_to(clips[0, 7, 3:6], (2, 3)))


def test_cubic_spline_exact_on_cubic_motion():
    t = np.arange(20.0)
    clips = np.zeros((1, 20, D))
    clips[0, :, 6] = 0.01 * t**3 - 0.2 * t**2 + t
    mask = np.zeros((1, 20, M), bool)
    mask[0, 5:12, 2] = True
    mask[0, :2, 2] = True  # start gap: hold frame 2
    out = make_filler("cubic").fill(clips, mask)
    np.testing.assert_allclose(out[0, 5:12, 6], clips[0, 5:12, 6], atol=1e-9)
    np.testing.assert_allclose(out[0, :2, 6], clips[0, 2, 6])
    lin = make_filler("linear").fill(clips, mask)
    interior = mask.copy()
    interior[0, :2] = False  # the held start is equally wrong for both
    assert hidden_error(lin, clips, interior) > 0.1  # a cubic is not linear: the test can tell


def test_interpolation_all_hidden_joint(rng):
    clips = low_rank_frames(rng, 8).reshape(1, 8, D)
    mask = np.zeros((1, 8, M), bool)
    mask[0, :, 4] = True
    with pytest.raises(GraphMoGlowError, match="hidden in every frame"):
        make_filler("linear").fill(clips, mask)
    train = low_rank_frames(rng, 50)
    out = make_filler("cubic").fit(train).fill(clips, mask)
    np.testing.assert_allclose(out[0, :, 12:15], np.broadcast_to(train[:, 12:15].mean(0), (8, 3)))


@pytest.mark.parametrize("name", ["gaussian", "pca"])
def test_per_frame_fillers_exact_on_low_rank_poses(rng, name):
    frames = low_rank_frames(rng, 340, rank=3)  # one draw: train and test share the subspace
    train, test = frames[:300], frames[300:].reshape(4, 10, D)
    mask = np.zeros((4, 10, M), bool)
    mask[:, :, [1, 4]] = True  # 2 of 6 joints hidden: 12 observed coordinates, rank 3
    mask[0, :5, 0] = True  # a second pattern
    filler = make_filler(name, **({"k": 3} if name == "pca" else {})).fit(train)
    out = filler.fill(test, mask)
    assert hidden_error(out, test, mask) < 1e-4
    mean = make_filler("mean").fit(train).fill(test, mask)
    assert hidden_error(mean, test, mask) > 1.0


def test_pca_k_chosen_on_validation(rng):
    frames = low_rank_frames(rng, 700, rank=3, noise=0.3)
    train, val = frames[:500], frames[500:].reshape(10, 20, D)
    mask = np.zeros((10, 20, M), bool)
    mask[:, :, 2] = True
    pca = PCAFiller().fit(train, val, mask)
    assert 3 <= pca.k <= 6
    assert pca.validation[0, pca.k] == min(pca.validation.values())
    assert pca.validation[0, 1] > 3 * pca.validation[0, pca.k]
    with pytest.raises(GraphMoGlowError, match="validation mask"):
        PCAFiller().fit(train, val)


def test_bad_input(rng):
    clips = low_rank_frames(rng, 10).reshape(1, 10, D)
    mask = np.zeros((1, 10, M), bool)
    with pytest.raises(GraphMoGlowError, match="mask has shape"):
        make_filler("linear").fill(clips, mask[..., :3])
    with pytest.raises(GraphMoGlowError, match="boolean"):
        make_filler("linear").fill(clips, mask.astype(int))
    bad = clips.copy()
    bad[0, 2, 0] = np.nan  # observed NaN
    with pytest.raises(GraphMoGlowError, match="NaN"):
        make_filler("linear").fill(bad, mask)
    mask[0, 1, 1] = True
    with pytest.raises(GraphMoGlowError, match="fitted"):
        make_filler("gaussian").fill(clips, mask)
    with pytest.raises(GraphMoGlowError, match="unknown baseline"):
        make_filler("magic")


# --- sanity figures on the prepared Bandai set (REFERENCE_NOTES: mean pose 9-18 cm; PCA 5.7 /
# 11.2 and conditional Gaussian 3.0 / 6.5 for right arm / left leg).  Reads the prepared folder
# that `graphmoglow prepare` writes (the session fixture `bandai_prepared`).


def test_bandai_gap_filling_sanity_figures(bandai_prepared):
    PREPARED = bandai_prepared
    from graphmoglow.skeleton import BANDAI21

    frames = {s: np.load(PREPARED / f"{s}.npz")["frames"].astype(np.float64) for s in ("train", "val", "test")}
    train, val, test = frames["train"][::2], frames["val"][::5, None], frames["test"][::5, None]
    m = BANDAI21.n_joints

    def hidden(group, n):
        mask = np.zeros((n, 1, m), bool)
        mask[..., list(BANDAI21.groups[group])] = True
        return mask

    def err(filled, truth, mask):
        d = np.linalg.norm((filled - truth)[..., :-3].reshape(*mask.shape, 3), axis=-1)
        return d[mask].mean()

    got = {}
    for group in ("right_arm", "left_leg"):
        mt = hidden(group, len(test))
        for name in ("mean", "gaussian", "pca"):
            f = make_filler(name, **({"ks": [1, 2, 4, 6, 8, 10, 15, 20]} if name == "pca" else {}))
            f.fit(train, val, hidden(group, len(val))) if name == "pca" else f.fit(train)
            got[group, name] = err(f.fill(test, mt), test, mt)
    assert 2.5 < got["right_arm", "gaussian"] < 3.6 and 5.5 < got["left_leg", "gaussian"] < 7.5
    assert 4.8 < got["right_arm", "pca"] < 6.5 and 9.5 < got["left_leg", "pca"] < 12.5
    assert 9 < got["right_arm", "mean"] < 18 and 9 < got["left_leg", "mean"] < 18


# --- fillers that see time: spatio-temporal Gaussian and time-delay PCA --------------------

TEMPORAL = ("st_gaussian", "td_pca")


def ar1_clips(rng: np.random.Generator, n: int, t: int, a: float) -> np.ndarray:
    """(n, t, D) clips whose every pose coordinate is an independent stationary AR(1), coefficient a."""
    x = np.empty((n, t, 3 * M))
    x[:, 0] = rng.normal(size=(n, 3 * M)) / np.sqrt(1 - a * a)
    for i in range(1, t):
        x[:, i] = a * x[:, i - 1] + rng.normal(size=(n, 3 * M))
    return np.concatenate([10 * x + 5, np.zeros((n, t, 3))], axis=-1)


def moving_average_clips(rng: np.random.Generator, n: int, t: int) -> np.ndarray:
    """(n, t, D) clips with pose_t = B0 z_t + B1 z_{t-1}, z white noise in R^2 (B0, B1 drawn once
    per call: split one call into train and test): rank 4 per frame, 2 (2h + 2) per window."""
    b0, b1 = rng.normal(size=(2, 3 * M, 2)) * 10
    z = rng.normal(size=(n, t + 1, 2))
    pose = z[:, 1:] @ b0.T + z[:, :-1] @ b1.T + 20
    return np.concatenate([pose, rng.normal(size=(n, t, 3))], axis=-1)


def test_st_gaussian_matches_the_ar1_conditional_mean(rng):
    a = 0.8
    train = ar1_clips(rng, 100, 600, a)
    test = ar1_clips(rng, 6, 30, a)
    mask = np.zeros((6, 30, M), bool)
    mask[:, 10, 2] = True  # one hidden frame: E[x_t | x_t-1, x_t+1] = a / (1 + a^2) (x_t-1 + x_t+1)
    mask[:, 20:23, 4] = True  # a 3-frame gap bridged between frames 19 and 23
    out = make_filler("st_gaussian", half_width=3, ridge_cm2=1e-6).fit(train).fill(test, mask)
    x = (test[..., : 3 * M] - 5) / 10
    want_one = a / (1 + a * a) * (x[:, 9, 6:9] + x[:, 11, 6:9])
    s = np.arange(1, 4)[:, None]  # AR(1) bridge: frame 19 + s between x_19 and x_23
    w0 = a**s * (1 - a ** (2 * (4 - s))) / (1 - a**8)
    w4 = a ** (4 - s) * (1 - a ** (2 * s)) / (1 - a**8)
    want_gap = w0 * x[:, 19:20, 12:15] + w4 * x[:, 23:24, 12:15]
    got = (out[..., : 3 * M] - 5) / 10
    # estimated from 60k windows: within a fifth of the conditional standard deviation (0.6-0.8)
    np.testing.assert_allclose(got[:, 10, 6:9], want_one, atol=0.12)
    np.testing.assert_allclose(got[:, 20:23, 12:15], want_gap, atol=0.12)
    per_frame = make_filler("gaussian").fit(train).fill(test, mask)  # independent joints: the mean pose
    assert hidden_error(per_frame, test, mask) > 1.8 * hidden_error(out, test, mask)


def test_gaussian_field_energy_is_the_product_of_the_window_densities(rng):
    torch = pytest.importorskip("torch")
    train, test = ar1_clips(rng, 20, 200, 0.6), ar1_clips(rng, 2, 11, 0.6)
    mask = np.zeros((2, 11, M), bool)
    mask[0, 0:2, 1] = mask[0, 6, 0] = mask[1, 9:, 2] = True  # a take's edge, inside, the other edge
    filler = make_filler("st_gaussian", half_width=2, ridge_cm2=0.5).fit(train)
    field = filler.gaussian_field(mask)
    assert sorted(map(tuple, field.frames)) == [(0, t) for t in range(9)] + [(1, t) for t in range(7, 11)]
    mean, cov = filler.window_stats(2)
    p3, t_len = 3 * M, 11

    def dense(pose):  # 1/5 sum_t 1/2 (w_t - mu)^T P_t (w_t - mu) over every window, P_t its (cut) window's
        total = 0.0
        for t in range(t_len):
            lo, hi = max(t - 2, 0), min(t + 2, t_len - 1)
            e = np.zeros(5 * p3, bool)
            e[(lo - t + 2) * p3 : (hi - t + 3) * p3] = True
            prec = np.linalg.inv(cov[np.ix_(e, e)] + 0.5 * np.eye(e.sum()))
            d = pose[lo : hi + 1].ravel() - mean[e]
            total += 0.5 * d @ prec @ d / 5
        return total

    pose = test[..., :p3].copy()
    moved = pose + rng.normal(0, 2.0, pose.shape) * np.repeat(mask, 3, axis=-1)
    got = field.energy(torch.as_tensor(moved)).numpy() - field.energy(torch.as_tensor(pose)).numpy()
    want = [dense(moved[i]) - dense(pose[i]) for i in range(2)]  # frames far from a hidden one cancel
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9)
    with pytest.raises(GraphMoGlowError, match="joints"):
        filler.gaussian_field(mask[..., :-1])


def test_joint_gaussian_fill_is_the_mode_of_the_field_and_its_precision_the_fields(rng):
    torch = pytest.importorskip("torch")
    train, test = ar1_clips(rng, 20, 200, 0.6), ar1_clips(rng, 2, 12, 0.6)
    mask = np.zeros((2, 12, M), bool)
    mask[0, 0:3, 1] = mask[0, 5:8, 0] = mask[1, 4:9, :2] = True
    filler = make_filler("joint_gaussian", half_width=2, ridge_cm2=0.5, controls=False).fit(train)
    out, prec = filler.fill_with_precision(test, mask)
    assert np.array_equal(out, filler.fill(test, mask))
    field = filler.gaussian_field(mask)
    p3 = 3 * M
    hid = np.repeat(mask, 3, axis=-1)
    x = torch.as_tensor(out[..., :p3])
    free = torch.tensor(out[..., :p3][hid], requires_grad=True)

    def energy(v):
        return field.energy(x.masked_scatter(torch.as_tensor(hid), v)).sum()

    grad = torch.autograd.grad(energy(free), free)[0]
    assert grad.abs().max() < 1e-8 * np.abs(out).max()  # the mode: no gradient
    hess = torch.autograd.functional.hessian(energy, free.detach()).numpy()
    cov = np.linalg.inv(hess)
    index = np.full(hid.shape, -1)
    index[hid] = np.arange(hid.sum())
    for i, t in zip(*np.nonzero(mask.any(axis=-1))):
        cols = np.flatnonzero(hid[i, t])
        block = prec.blocks[prec.group[i, t]]
        np.testing.assert_allclose(block[np.ix_(cols, cols)], np.linalg.inv(cov[np.ix_(index[i, t, cols], index[i, t, cols])]),
                                   rtol=1e-6, atol=1e-9)
    assert (prec.group[~mask.any(axis=-1)] == -1).all()
    st = make_filler("st_gaussian", half_width=2, ridge_cm2=0.5).fit(train)
    one = mask.copy()
    one[:] = False
    one[0, 6, 0] = True  # a lone hidden marker: its window is everything the field knows of it
    assert np.abs(filler.fill(test, one) - st.fill(test, one)).max() < 0.2 * np.abs(st.fill(test, one) - test).max() + 1e-9


@pytest.mark.parametrize("name", TEMPORAL)
def test_temporal_fillers_exact_where_the_window_determines_the_pose(rng, name):
    clips = moving_average_clips(rng, 34, 60)
    train, test = clips[:30], clips[30:, :30]
    mask = np.zeros((4, 30, M), bool)
    mask[:, 10:14, 1:] = True  # 5 of 6 joints hidden for 4 frames: 3 coordinates < rank 4 per frame
    mask[:, :2, 2] = True  # at the clip start the window shrinks
    mask[1, 27:, [0, 3]] = True  # and at its end
    params = {"half_width": 2, "ridge_cm2": 1e-5} if name == "st_gaussian" else {"half_width": 2, "k": 12}
    out = make_filler(name, **params).fit(train).fill(test, mask)
    assert hidden_error(out, test, mask) < 1e-4
    for per_frame in ("gaussian", "pca"):
        assert hidden_error(make_filler(per_frame).fit(train).fill(test, mask), test, mask) > 1.0


def test_st_gaussian_is_the_direct_conditional_of_the_shrunk_window(rng):
    train, test = ar1_clips(rng, 20, 200, 0.6), ar1_clips(rng, 1, 12, 0.6)
    mask = rng.random((1, 12, M)) < 0.4
    filler = make_filler("st_gaussian", half_width=2, ridge_cm2=0.5).fit(train)
    out = filler.fill(test, mask)
    mean, cov = filler.window_stats(2)
    p3 = 3 * M
    for t in range(12):  # x_h = mu_h + S_ho (S_oo + r I)^-1 (x_o - mu_o) over the frames that exist
        lo, hi = max(t - 2, 0), min(t + 2, 11)
        e = np.zeros(5 * p3, bool)
        e[(lo - t + 2) * p3 : (hi - t + 3) * p3] = True
        hidden = np.repeat(mask[0, lo : hi + 1], 3, axis=-1).ravel()
        centre = np.zeros(len(hidden), bool)
        centre[(t - lo) * p3 : (t - lo + 1) * p3] = np.repeat(mask[0, t], 3)
        mu, s = mean[e], cov[np.ix_(e, e)]
        o = ~hidden
        x_o = test[0, lo : hi + 1, :p3].ravel()[o]
        want = mu[centre] + s[np.ix_(centre, o)] @ np.linalg.solve(s[np.ix_(o, o)] + 0.5 * np.eye(o.sum()), x_o - mu[o])
        np.testing.assert_allclose(out[0, t, :p3][np.repeat(mask[0, t], 3)], want, rtol=1e-9, atol=1e-9)


def test_st_gaussian_precision_is_the_inverse_conditional_covariance_of_the_frame(rng):
    train, test = ar1_clips(rng, 20, 200, 0.6), ar1_clips(rng, 1, 12, 0.6)
    mask = rng.random((1, 12, M)) < 0.4
    mask[0, 5] = False  # a frame with nothing hidden has no block
    filler = make_filler("st_gaussian", half_width=2, ridge_cm2=0.5).fit(train)
    out, prec = filler.fill_with_precision(test, mask)
    assert np.array_equal(out, filler.fill(test, mask))
    mean, cov = filler.window_stats(2)
    p3 = 3 * M
    for t in range(12):  # the model is N(mu, S + r I): Cov(x_u | x_o) = C_uu - C_uo C_oo^-1 C_ou
        if not mask[0, t].any():
            assert prec.group[0, t] == -1
            continue
        lo, hi = max(t - 2, 0), min(t + 2, 11)
        e = np.zeros(5 * p3, bool)
        e[(lo - t + 2) * p3 : (hi - t + 3) * p3] = True
        c = cov[np.ix_(e, e)] + 0.5 * np.eye(e.sum())
        u = np.repeat(mask[0, lo : hi + 1], 3, axis=-1).ravel()
        cond = c[np.ix_(u, u)] - c[np.ix_(u, ~u)] @ np.linalg.solve(c[np.ix_(~u, ~u)], c[np.ix_(~u, u)])
        centre = np.zeros(len(u), bool)
        centre[(t - lo) * p3 : (t - lo + 1) * p3] = np.repeat(mask[0, t], 3)
        want = np.linalg.inv(cond[np.ix_(centre[u], centre[u])])
        cols = np.repeat(mask[0, t], 3)
        block = prec.blocks[prec.group[0, t]]
        np.testing.assert_allclose(block[np.ix_(cols, cols)], want, rtol=1e-7, atol=1e-9)
        assert not block[~cols].any() and not block[:, ~cols].any()
    with pytest.raises(GraphMoGlowError, match="no precision"):
        make_filler("td_pca", half_width=1, k=3).fit(train).fill_with_precision(test, mask)


@pytest.mark.parametrize("name", TEMPORAL)
def test_temporal_fillers_any_mask_pattern(rng, name):
    train = moving_average_clips(rng, 10, 50)
    filler = make_filler(name, half_width=3).fit(train)
    for n, t in ((3, 15), (2, 1), (1, 4)):  # clips shorter than the window too
        clips = train[:n, 20 : 20 + t]
        for mask in (rng.random((n, t, M)) < 0.5, np.ones((n, t, M), bool), np.zeros((n, t, M), bool)):
            out = filler.fill(clips, mask)
            assert out.shape == clips.shape and np.isfinite(out).all()
            keep = np.concatenate([np.repeat(~mask, 3, axis=-1), np.ones((n, t, 3), bool)], axis=-1)
            assert np.array_equal(out[keep], clips[keep])
        # grouping by pattern never mixes sequences: the batch equals one sequence at a time
        mask = rng.random((n, t, M)) < 0.5
        one_by_one = np.concatenate([filler.fill(clips[i : i + 1], mask[i : i + 1]) for i in range(n)])
        np.testing.assert_allclose(filler.fill(clips, mask), one_by_one, rtol=1e-12, atol=1e-10)


def test_temporal_parameters_chosen_on_validation(rng):
    a = 0.9
    train, val = ar1_clips(rng, 20, 200, a), ar1_clips(rng, 8, 40, a)
    mask = np.zeros((8, 40, M), bool)
    mask[:, 15:19, :3] = True
    st = make_filler("st_gaussian", half_widths=[0, 1, 3], ridges_cm2=[1e-3, 1e3]).fit(train, val, mask)
    assert set(st.validation) == {(h, r) for h in (0, 1, 3) for r in (1e-3, 1e3)}
    assert (st.half_width, st.ridge_cm2) == min(st.validation, key=st.validation.get)
    assert st.half_width > 0 and st.validation[0, 1e-3] > 1.5 * st.validation[st.half_width, st.ridge_cm2]
    scored = st.validation[st.half_width, st.ridge_cm2]  # scored on the frames around the gap: the same
    assert scored == pytest.approx(hidden_error(st.fill(val, mask), val, mask), rel=1e-12)
    clips = moving_average_clips(rng, 28, 40)
    mask = np.zeros((8, 40, M), bool)
    mask[:, 15:19, 1:] = True
    td = make_filler("td_pca", half_widths=[0, 2], ks=[1, 12, 30]).fit(clips[:20], clips[20:], mask)
    assert set(td.validation) == {(0, 1), (0, 12), (0, 18), (2, 1), (2, 12), (2, 30)}  # k <= window size
    assert (td.half_width, td.k) == min(td.validation, key=td.validation.get) == (2, 12)  # the true rank
    with pytest.raises(GraphMoGlowError, match="validation mask"):
        make_filler("td_pca").fit(train, val)


def test_temporal_bad_input(rng):
    train = moving_average_clips(rng, 2, 20)
    clips = moving_average_clips(rng, 1, 10)
    mask = np.zeros((1, 10, M), bool)
    mask[0, 3, 1] = True
    for name in TEMPORAL:
        with pytest.raises(GraphMoGlowError, match="fitted"):
            make_filler(name, half_width=1).fill(clips, mask)
        filler = make_filler(name, half_width=1).fit(train)
        with pytest.raises(GraphMoGlowError, match="mask has shape"):
            filler.fill(clips, mask[:, :5])
        bad = clips.copy()
        bad[0, 4, 3] = np.nan  # observed
        with pytest.raises(GraphMoGlowError, match="NaN"):
            filler.fill(bad, mask)
        with pytest.raises(GraphMoGlowError, match="at least two windows"):
            make_filler(name, half_width=12).fit(train).fill(clips, mask)  # 25-frame windows, 20-frame clips
        with pytest.raises(GraphMoGlowError, match="half-widths"):
            make_filler(name, half_width=-1)
        with pytest.raises(GraphMoGlowError, match="NaN"):
            make_filler(name).fit(np.full((2, 5, D), np.nan))
    with pytest.raises(GraphMoGlowError, match="ridges"):
        make_filler("st_gaussian", ridge_cm2=0.0)
    with pytest.raises(GraphMoGlowError, match="components"):
        make_filler("td_pca", k=0)
    with pytest.raises(GraphMoGlowError, match="training data must be"):
        make_filler("st_gaussian").fit([np.zeros((5, D)), np.zeros((5, D + 3))])


def test_bandai_st_gaussian_beats_per_frame_gaussian(bandai_prepared):
    """Validation split, right arm hidden in the first 10 frames of every window (the paper's protocol)."""
    from graphmoglow.data import load_prepared
    from graphmoglow.masks import parse_mask

    data = load_prepared(bandai_prepared)
    val = data.windows("val").astype(np.float64)
    mask = parse_mask("right_arm", data.skeleton).build(len(val), val.shape[1], data.skeleton.n_joints,
                                                          default_span=(0, 10))
    train = data.clips("train")[::2]  # half the clips: enough for 315 x 315 statistics, and faster
    st = make_filler("st_gaussian", half_width=2, ridge_cm2=1e-3).fit(train).fill(val, mask)
    per_frame = make_filler("gaussian").fit(train).fill(val, mask)
    e_st, e_pf = (hidden_error_of(x, val, mask) for x in (st, per_frame))
    assert 1.5 < e_st < 0.85 * e_pf < 4.0, (e_st, e_pf)


def hidden_error_of(filled: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    d = np.linalg.norm((filled - truth)[..., :-3].reshape(*mask.shape, 3), axis=-1)
    return float(d[mask].mean())


def test_precision_comes_back_as_a_value_and_leaves_no_state(rng):
    from graphmoglow.reconstruction.baselines import FramePrecision, TakePrecision

    train = low_rank_frames(rng, 300, noise=0.5)
    clips = low_rank_frames(rng, 2 * 12).reshape(2, 12, D)
    mask = np.zeros((2, 12, M), bool)
    mask[0, 3:6, 1] = True
    filler = make_filler("joint_gaussian", half_width=1, ridge_cm2=1e-3).fit(train)
    before = dict(vars(filler))
    plain, none = filler.fill_as(clips, mask)
    frame_fill, frame = filler.fill_as(clips, mask, "frame")
    take_fill, take = filler.fill_as(clips, mask, "take")
    assert none is None and isinstance(frame, FramePrecision) and isinstance(take, TakePrecision)
    assert np.array_equal(plain, frame_fill) and np.array_equal(plain, take_fill)
    assert take.matrices[0].shape == (9, 9) and take.matrices[1].shape == (0, 0)
    assert (frame.group[0, 3:6] >= 0).all() and (frame.group[1] == -1).all()
    assert set(vars(filler)) == set(before)  # no attribute set around a fill
    with pytest.raises(GraphMoGlowError, match="no joint precision"):
        make_filler("st_gaussian", half_width=1, ridge_cm2=1e-3).fit(train).fill_as(clips, mask, "take")
    with pytest.raises(GraphMoGlowError, match="no precision"):
        make_filler("linear").fill_as(clips, mask, "frame")


def test_a_fitted_gaussian_travels_as_a_dict_of_arrays(rng):
    from graphmoglow.reconstruction.starts import baseline_from_arrays

    train = low_rank_frames(rng, 300, noise=0.5)
    clips = low_rank_frames(rng, 2 * 12).reshape(2, 12, D)
    mask = rng.random((2, 12, M)) < 0.3
    for name in ("st_gaussian", "joint_gaussian"):
        fitted = make_filler(name, half_width=2, ridge_cm2=1e-3).fit(train)
        arrays = fitted.to_arrays()
        assert all(isinstance(v, np.ndarray) for v in arrays.values())
        restored = baseline_from_arrays(name, arrays)
        for kind in (None, "frame") + (("take",) if name == "joint_gaussian" else ()):
            a, pa = fitted.fill_as(clips, mask, kind)
            b, pb = restored.fill_as(clips, mask, kind)
            assert np.array_equal(a, b)
    with pytest.raises(GraphMoGlowError, match="no array form"):
        baseline_from_arrays("linear", {})


def test_the_compact_form_is_the_float32_upper_triangle_and_fills_alike(rng):
    from graphmoglow.reconstruction.starts import baseline_from_arrays

    train = low_rank_frames(rng, 300, noise=0.5)
    clips = low_rank_frames(rng, 2 * 12).reshape(2, 12, D)
    mask = rng.random((2, 12, M)) < 0.3
    fitted = make_filler("joint_gaussian", half_width=2, ridge_cm2=1e-3).fit(train)
    full, compact = fitted.to_arrays(), fitted.to_arrays(compact=True)
    n = len(full["window_mean"])
    assert compact["window_cov_upper"].shape == (n * (n + 1) // 2,) and compact["window_cov_upper"].dtype == np.float32
    restored = baseline_from_arrays("joint_gaussian", compact)
    np.testing.assert_allclose(restored.fill(clips, mask), fitted.fill(clips, mask), atol=1e-2)  # of tens of cm
    bad = dict(compact, window_cov_upper=compact["window_cov_upper"][:-1])
    with pytest.raises(GraphMoGlowError, match="upper-triangle"):
        baseline_from_arrays("joint_gaussian", bad)


def test_fit_baseline_is_the_one_rule(rng):
    from graphmoglow.reconstruction.chosen import BASELINE_PARAMS
    from graphmoglow.reconstruction.starts import fit_baseline

    train = low_rank_frames(rng, 400, noise=0.5).reshape(20, 20, D)
    chosen = fit_baseline("st_gaussian", train)  # the values chosen on validation
    assert (chosen.half_width, chosen.ridge_cm2) == tuple(BASELINE_PARAMS["st_gaussian"].values())
    assert fit_baseline("joint_gaussian", train).half_width == 9  # 12 narrowed to the 20-frame windows
    own = fit_baseline("st_gaussian", train, {"half_width": 1, "ridge_cm2": 1e-2})
    assert (own.half_width, own.ridge_cm2) == (1, 1e-2)
    val = low_rank_frames(rng, 60, noise=0.5).reshape(3, 20, D)
    vmask = np.zeros((3, 20, M), bool)
    vmask[:, 5:9, 2] = True
    grid = fit_baseline("st_gaussian", train, {}, val, vmask)  # {}: the grid, chosen on validation
    assert len(grid.validation) == 30 and grid.half_width in (0, 1, 2, 4, 8)


def test_joint_gaussian_dense_fill_is_its_sparse_fill(rng):
    """`fill_dense` (one dense field per take length, GapFlow's base) gives the sparse solve's mode."""
    train, test = ar1_clips(rng, 20, 200, 0.6), ar1_clips(rng, 3, 12, 0.6)
    mask = np.zeros((3, 12, M), bool)
    mask[0, 0:3, 1] = mask[0, 5:8, 0] = mask[1, 4:9, :2] = True  # take 2: nothing hidden
    filler = make_filler("joint_gaussian", half_width=2, ridge_cm2=0.5, controls=False).fit(train)
    dense = filler.fill_dense(test, mask)
    np.testing.assert_allclose(dense, filler.fill(test, mask), rtol=0, atol=1e-9)
    obs = ~np.repeat(mask, 3, axis=-1)
    assert np.array_equal(dense[..., : 3 * M][obs], test[..., : 3 * M][obs]) and np.array_equal(dense[2], test[2])
