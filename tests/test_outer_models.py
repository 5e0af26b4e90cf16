"""CEM finds known maxima; the Q-network learns from (context, pose, R^f) triples to choose poses that follow
where the target is in the depth image; its files round-trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fixture_bench.outer.cem import CEMConfig, cem_maximize
from fixture_bench.outer.qnet import FitConfig, QNet, QNetConfig

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(autouse=True)
def one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)  # the machine's other core runs the lead's physics
    yield
    torch.set_num_threads(old)


# --------------------------------------------------------------------------------------------- #
# CEM
# --------------------------------------------------------------------------------------------- #
def test_cem_finds_a_known_maximum():
    low, high = np.array([-1.0, 0.0, -30.0]), np.array([1.0, 2.0, 30.0])
    target = np.array([0.42, 1.61, -12.0])
    scale = high - low
    calls = []

    def f(x):
        calls.append(x.shape)
        return -np.sum(((x - target) / scale) ** 2, axis=1)

    r = cem_maximize(f, low, high, CEMConfig(), seed=0)
    assert np.all(np.abs(r.x - target) / scale < 0.02), r.x
    assert calls == [(64, 3)] * 6 and r.evaluations == 384  # batched: one call of M poses per iteration
    np.testing.assert_array_equal(r.x, cem_maximize(f, low, high, CEMConfig(), seed=0).x)  # seeded


def test_cem_maximum_on_the_boundary_and_next_to_a_cliff():
    # The maximum sits at the box's edge x = 1 in one dimension, and a cliff (0) lies right beside the best band.
    def f(x):
        v = x[:, 0] - (x[:, 1] - 0.3) ** 2
        return np.where(np.abs(x[:, 1] - 0.3) < 0.05, v, np.minimum(v, 0.0) - 1.0)

    r = cem_maximize(f, [0.0, 0.0], [1.0, 1.0], CEMConfig(num_samples=100, num_elite=10), seed=1)
    assert r.x[0] > 0.98 and abs(r.x[1] - 0.3) < 0.05 and r.value > 0.97


def test_cem_rejects_bad_arguments():
    for kw, match in [(dict(num_samples=0), "num_samples"), (dict(num_elite=100), "num_elite"), (dict(iterations=0), "iterations"),
                      (dict(init_std_frac=0.0), "init_std_frac")]:
        with pytest.raises(ValueError, match=match):
            CEMConfig(**kw)
    with pytest.raises(ValueError, match="low must be < high"):
        cem_maximize(lambda x: x[:, 0], [1.0], [0.0])
    with pytest.raises(ValueError, match="must return 64 values"):
        cem_maximize(lambda x: x[:3, 0], [0.0], [1.0])
    with pytest.raises(ValueError, match="non-finite"):
        cem_maximize(lambda x: np.full(len(x), np.nan), [0.0], [1.0])


# --------------------------------------------------------------------------------------------- #
# The Q-network on synthetic contexts
# --------------------------------------------------------------------------------------------- #
POSE_LOW = np.array([-0.06, -0.045, -30.0])  # x, y (m, table frame), yaw (deg)
POSE_HIGH = np.array([0.06, 0.045, 30.0])
M_PER_PX = 0.2 / 80  # ContextCameraConfig: 80 px over 0.2 m


def synthetic_contexts(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Depth images like fixture_context(): float32 metres (n, 60, 80), the table 0.6 m below the camera and
    a 3 cm tall block (the hole's box) 10 x 10 px at a random place; and each context's optimal pose: the
    fixture 1 cm beyond the block's centre in x, level with it in y, yaw 0."""
    depth = np.full((n, 60, 80), 0.6, dtype=np.float32)
    depth += rng.normal(0, 5e-4, size=depth.shape).astype(np.float32)  # sensor noise, ~0.5 mm
    cx = rng.uniform(24, 56, size=n)
    cy = rng.uniform(18, 42, size=n)
    for i in range(n):
        x0, y0 = int(round(cx[i])) - 5, int(round(cy[i])) - 5
        depth[i, y0:y0 + 10, x0:x0 + 10] = 0.57
    best = np.stack([(cx - 40) * M_PER_PX + 0.01, (cy - 30) * M_PER_PX, np.zeros(n)], axis=1)
    return depth, best


def true_rf(poses: np.ndarray, best: np.ndarray) -> np.ndarray:
    """Expected R^f: a peak at the optimal pose, and 0 where the fixture sits over the block (a cliff 1 cm
    before the optimum)."""
    d = (poses - best) / np.array([0.02, 0.02, 25.0])
    rf = np.exp(-0.5 * np.sum(d ** 2, axis=1))
    return np.where(poses[:, 0] < best[:, 0] - 0.01, 0.0, rf)


def norm_err(p: np.ndarray, best: np.ndarray) -> np.ndarray:
    return np.linalg.norm((p - best) / (POSE_HIGH - POSE_LOW), axis=1)


def test_qnet_choice_tracks_the_target_in_the_image(tmp_path):
    rng = np.random.default_rng(0)
    n_ctx, per_ctx = 160, 16
    ctx, best = synthetic_contexts(rng, n_ctx)
    # Triples as an outer loop gathers them: half the poses uniform over the box, half near good poses.
    idx = np.repeat(np.arange(n_ctx), per_ctx)
    uniform = POSE_LOW + rng.random((n_ctx * per_ctx, 3)) * (POSE_HIGH - POSE_LOW)
    near = np.clip(best[idx] + rng.normal(0, 1, (n_ctx * per_ctx, 3)) * np.array([0.02, 0.02, 15.0]), POSE_LOW, POSE_HIGH)
    poses = np.where((np.arange(n_ctx * per_ctx) % 2 == 0)[:, None], uniform, near)
    rf = rng.binomial(10, true_rf(poses, best[idx])) / 10.0  # a scripted probe's success over 10 episodes

    net = QNet(POSE_LOW, POSE_HIGH, QNetConfig(), seed=0)
    hist = net.fit(ctx, idx, poses, rf, FitConfig(epochs=30, lr=2e-3, batch=128, seed=0))
    assert hist[-1]["mse"] < 0.5 * hist[0]["mse"]

    test_ctx, test_best = synthetic_contexts(np.random.default_rng(1), 24)
    chosen = np.stack([net.best_pose(test_ctx[i], CEMConfig(), seed=i).x for i in range(len(test_ctx))])
    err = norm_err(chosen, test_best).mean()
    # The best context-blind pose: the one pose closest on average to every context's optimum (CEM over poses).
    blind = cem_maximize(lambda x: -np.array([norm_err(np.repeat(p[None], len(test_best), 0), test_best).mean() for p in x]),
                         POSE_LOW, POSE_HIGH, CEMConfig(num_samples=200, num_elite=20, iterations=8), seed=0)
    blind_err = -blind.value
    assert err < 0.4 * blind_err, f"Q-net pose error {err:.3f} vs best context-blind pose {blind_err:.3f}"
    # It follows the block: the chosen x and y move with the optimum's.
    assert np.corrcoef(chosen[:, 0], test_best[:, 0])[0, 1] > 0.9
    assert np.corrcoef(chosen[:, 1], test_best[:, 1])[0, 1] > 0.9
    # And the chosen poses are good ones, not on the cliff.
    assert true_rf(chosen, test_best).mean() > 0.6

    path = net.save(tmp_path / "q.pt")
    with pytest.raises(FileExistsError):
        net.save(path)
    net2 = QNet.load(path)
    q1 = net(test_ctx[:4], chosen[:4])
    np.testing.assert_array_equal(q1.detach().numpy(), net2(test_ctx[:4], chosen[:4]).detach().numpy())
    assert net2.fit_history == net.fit_history and net2.cfg == net.cfg
    net.save(path, overwrite=True)
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_best_pose_with_a_feasibility_mask_searches_only_feasible_poses():
    ctx = synthetic_contexts(np.random.default_rng(4), 1)[0][0]
    net = QNet(POSE_LOW, POSE_HIGH, QNetConfig(), seed=3)
    free = net.best_pose(ctx, CEMConfig(), seed=0)
    # forbid the half of the box (in x) that holds the unmasked argmax, and a margin beyond it
    mid = 0.5 * (POSE_LOW[0] + POSE_HIGH[0])
    if free.x[0] > mid:
        feasible = lambda x: x[:, 0] < mid  # noqa: E731
    else:
        feasible = lambda x: x[:, 0] > mid  # noqa: E731
    masked = net.best_pose(ctx, CEMConfig(), seed=0, feasible=feasible)
    assert feasible(masked.x[None])[0]
    # as good as the best of many uniform feasible poses (the CEM's job within the mask)
    samples = POSE_LOW + np.random.default_rng(5).random((4000, 3)) * (POSE_HIGH - POSE_LOW)
    samples = samples[feasible(samples)]
    q = net(np.repeat(ctx[None], len(samples), 0), samples).detach().numpy()
    assert masked.value >= np.quantile(q, 0.99)
    with pytest.raises(ValueError, match="feasible returned shape"):
        net.best_pose(ctx, CEMConfig(), seed=0, feasible=lambda x: np.ones(3, dtype=bool))


def test_qnet_fit_does_not_collapse_on_mostly_zero_rewards():
    """Most rounds of an outer loop score 0 (the peg's: mean R^f 0.07): squared error through the sigmoid fitted
    those to ~1e-9 everywhere, a dead network. The cross-entropy fit must still rank the rounds."""
    rng = np.random.default_rng(2)
    n_ctx, per_ctx = 32, 12
    ctx, best = synthetic_contexts(rng, n_ctx)
    idx = np.repeat(np.arange(n_ctx), per_ctx)
    poses = POSE_LOW + rng.random((n_ctx * per_ctx, 3)) * (POSE_HIGH - POSE_LOW)
    rf = 0.5 * true_rf(poses, best[idx])  # uniform poses: mostly ~0 (mean 0.056), a few near 0.5
    assert rf.mean() < 0.1
    net = QNet(POSE_LOW, POSE_HIGH, QNetConfig(), seed=0)
    hist = net.fit(ctx, idx, poses, rf, FitConfig(epochs=150, seed=0))
    with torch.no_grad():
        pred = net(ctx[idx], poses).numpy()
    # the squared-error fit on these triples: correlation 0.14, every prediction below 1e-9 (2026-12-15)
    assert np.corrcoef(pred, rf)[0, 1] > 0.8 and pred.max() > 0.2
    assert hist[-1]["mse"] < 0.5 * float(np.mean(rf ** 2))  # predicting 0 everywhere scores mean(rf^2)


def test_qnet_rejects_bad_inputs():
    net = QNet(POSE_LOW, POSE_HIGH, QNetConfig(channels=(4, 4, 4), hidden=8))
    ctx, best = synthetic_contexts(np.random.default_rng(0), 2)
    q = net(ctx, best)
    assert q.shape == (2,) and torch.all((q > 0) & (q < 1))
    assert net(ctx[:, None], best).shape == (2,)  # (n, 1, 60, 80) too
    for args, match in [
        ((ctx[:, :30], best), r"shape \(n, 60, 80\)"),
        ((-ctx, best), ">= 0"),
        ((ctx, best[:, :2]), r"shape \(n, 3\)"),
        ((ctx, best + np.array([1.0, 0, 0])), "outside the pose box: dimension 0"),
        ((ctx, best[:1]), "2 contexts but 1 poses"),
    ]:
        with pytest.raises(ValueError, match=match):
            net(*args)
    good = dict(contexts=ctx, context_index=np.array([0, 1]), poses=best, rewards=np.array([0.5, 1.0]))
    for change, match in [(dict(rewards=np.array([0.5, 1.5])), r"in \[0, 1\]"), (dict(context_index=np.array([0, 2])), r"in \[0, 2\)"),
                          (dict(context_index=np.array([0.0, 1.0])), "ints"), (dict(rewards=np.array([0.5])), "same length")]:
        with pytest.raises(ValueError, match=match):
            net.fit(**{**good, **change}, cfg=FitConfig(epochs=1))
    with pytest.raises(ValueError, match="one context"):
        net.best_pose(ctx)
    for kw, match in [(dict(epochs=0), "epochs"), (dict(lr=-1.0), "lr"), (dict(seed=-1), "seed")]:
        with pytest.raises(ValueError, match=match):
            FitConfig(**kw)
    with pytest.raises(ValueError, match="depth_scale_m"):
        QNetConfig(depth_scale_m=0.0)


def test_qnet_strides_and_relative_pose_build_save_and_load(tmp_path):
    ctx, best = synthetic_contexts(np.random.default_rng(6), 3)
    for bad, match in [(dict(strides=(2, 2)), "strides"), (dict(strides=(3, 1, 1)), "strides"),
                       (dict(relative_pose=1), "relative_pose")]:
        with pytest.raises(ValueError, match=match):
            QNetConfig(**bad)
    cfg = QNetConfig(channels=(4, 4, 4), hidden=8, strides=(1, 1, 1), relative_pose=True)
    net = QNet(POSE_LOW, POSE_HIGH, cfg, seed=1)
    assert net.keypoints.xs.numel() == 60 * 80  # the keypoints at the image's resolution
    feats = net.encode(net.check_contexts(ctx))
    assert feats.shape == (3, 3)  # the image enters only as the anchor, one value per pose dimension
    q = net(ctx, best)
    assert q.shape == (3,) and torch.all((q > 0) & (q < 1))
    # the head reads pose - anchor: moving the anchor and the pose by the same step gives the same Q_w
    with torch.no_grad():
        p = net.check_poses(best)
        step = 0.1 * (net.pose_high - net.pose_low) / 2  # 0.1 in normalised units
        shifted = feats + 0.1
        np.testing.assert_allclose(net.q_from_features(shifted, p + step).numpy(), net.q_from_features(feats, p).numpy(),
                                   rtol=1e-5, atol=1e-6)
    path = net.save(tmp_path / "rel.pt")
    net2 = QNet.load(path)
    assert net2.cfg == cfg
    np.testing.assert_array_equal(net2(ctx, best).detach().numpy(), q.detach().numpy())

    # a file written before the two fields existed loads as the default network it was
    old = QNet(POSE_LOW, POSE_HIGH, QNetConfig(channels=(4, 4, 4), hidden=8), seed=2)
    payload_path = old.save(tmp_path / "old.pt")
    payload = torch.load(payload_path, weights_only=True)
    del payload["config"]["strides"], payload["config"]["relative_pose"]
    torch.save(payload, tmp_path / "old_format.pt")
    loaded = QNet.load(tmp_path / "old_format.pt")
    assert loaded.cfg == old.cfg and loaded.anchor is None
    np.testing.assert_array_equal(loaded(ctx, best).detach().numpy(), old(ctx, best).detach().numpy())
