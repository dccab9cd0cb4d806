"""Granger leadership: checked against statsmodels, a per-window loop, and synthetic leader-follower pairs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.signal import lfilter
from statsmodels.regression.linear_model import OLS
from statsmodels.tsa.stattools import grangercausalitytests

from hmars_rl.analysis.granger import (
    DirectionStats,
    GrangerConfig,
    GrangerResult,
    full_rss_by_lag,
    granger_direction,
    granger_leadership,
    leader_labels,
    min_surrogates,
    min_window_samples,
    residual_sums,
    select_lag,
    series_samples_needed,
    shift_offsets,
    summarise_leadership,
    velocity_series,
)
from hmars_rl.config import from_dict
from hmars_rl.errors import ConfigError
from hmars_rl.stats import mean_ci

AS_GIVEN = dict(velocity="as_given")


def ar1(rng: np.random.Generator, n: int, phi: float = 0.6) -> np.ndarray:
    """An AR(1) series: autocorrelated like a teammate's speed, so own lags matter."""
    return lfilter([1.0], [1.0, -phi], rng.normal(size=n))


def follower_pair(rng: np.random.Generator, n: int, delay: int = 2, noise: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) with b_t = a_{t - delay} + noise: a leads, b follows."""
    a = ar1(rng, n + delay)
    return a[delay:], a[:-delay] + noise * rng.normal(size=n)


def windows(v: np.ndarray, n: int, step: int) -> np.ndarray:
    return np.lib.stride_tricks.sliding_window_view(v, n)[::step]


def loop_design(y: np.ndarray, x: np.ndarray, lag: int, trim: int, with_x: bool) -> tuple[np.ndarray, np.ndarray]:
    """Target and design row by row: the plain reference for the batched lag matrices."""
    rows = [[1.0] + [y[t - j] for j in range(1, lag + 1)] + ([x[t - j] for j in range(1, lag + 1)] if with_x else [])
            for t in range(trim, len(y))]
    return y[trim:], np.array(rows)


def test_f_matches_statsmodels_ssr_ftest():
    rng = np.random.default_rng(0)
    a, b = follower_pair(rng, 400, noise=2.0)
    cfg = GrangerConfig(window_s=40, step_s=15, max_lag=4, ic="aic", **AS_GIVEN)
    res = granger_leadership(a, b, 1.0, cfg)
    wa, wb = windows(a, 40, 15), windows(b, 40, 15)
    for stats_, (wy, wx) in ((res.a_to_b, (wb, wa)), (res.b_to_a, (wa, wb))):
        assert len(set(stats_.lag.tolist())) > 1  # several orders chosen: the per-lag samples are exercised
        for i, lag in enumerate(stats_.lag.tolist()):
            # statsmodels tests whether the second column Granger-causes the first.
            f, p, df_denom, df_num = grangercausalitytests(np.column_stack([wy[i], wx[i]]), [lag])[lag][0]["ssr_ftest"]
            np.testing.assert_allclose([stats_.f[i], stats_.f_p_value[i]], [f, p], rtol=1e-6, atol=1e-12)
            assert (stats_.df_denom[i], lag) == (df_denom, df_num)
    plain = granger_leadership(a, b, 1.0, dataclasses.replace(cfg, null="f"))
    np.testing.assert_array_equal(plain.a_to_b.p_value, res.a_to_b.f_p_value)  # the same F-test under either null
    np.testing.assert_array_equal(plain.a_to_b.f_p_value, plain.a_to_b.p_value)


@pytest.mark.parametrize("lag,trim", [(1, 1), (2, 4), (3, 3), (4, 4)])
def test_batched_rss_matches_per_window_ols(lag, trim):
    rng = np.random.default_rng(lag)
    y, x = rng.normal(size=(6, 30)), ar1(rng, 180).reshape(6, 30)
    rss_r, rss_f, full_rank = residual_sums(y, x, lag, trim)
    for i in range(6):
        ref_r = OLS(*loop_design(y[i], x[i], lag, trim, with_x=False)).fit().ssr
        ref_f = OLS(*loop_design(y[i], x[i], lag, trim, with_x=True)).fit().ssr
        np.testing.assert_allclose([rss_r[i], rss_f[i]], [ref_r, ref_f], rtol=1e-9)
    assert full_rank.all()


@pytest.mark.parametrize("ic", ["aic", "bic"])
def test_lag_selection_matches_per_window_ols(ic):
    rng = np.random.default_rng(3)
    a, b = follower_pair(rng, 600, delay=3, noise=1.5)
    y, x, max_lag = windows(b, 50, 25), windows(a, 50, 25), 5
    fits = [[OLS(*loop_design(y[i], x[i], p, max_lag, with_x=True)).fit() for p in range(1, max_lag + 1)]
            for i in range(len(y))]
    np.testing.assert_allclose(full_rss_by_lag(y, x, max_lag), np.array([[f.ssr for f in w] for w in fits]).T, rtol=1e-9)
    expected = [1 + int(np.argmin([getattr(f, ic) for f in w])) for w in fits]
    assert select_lag(y, x, max_lag, ic).tolist() == expected


def test_delayed_noisy_copy_is_the_follower():
    rng = np.random.default_rng(1)
    a, b = follower_pair(rng, 2000, delay=2, noise=0.7)
    cfg = GrangerConfig(window_s=20, step_s=5, surrogates=49, **AS_GIVEN)
    res = granger_leadership(a, b, 0.5, cfg)
    assert res.share["a"] > 0.9 and res.share["b"] < 0.05
    swapped = granger_leadership(b, a, 0.5, cfg)
    assert swapped.leader == [{"a": "b", "b": "a"}.get(x) for x in res.leader]


def test_two_dimensional_follower_led_by_speed():
    rng = np.random.default_rng(2)
    speed = 1.0 + np.abs(ar1(rng, 1500, phi=0.8))
    heading = np.cumsum(0.3 * rng.normal(size=1500))
    lead = np.cumsum(speed[:, None] * np.column_stack([np.cos(heading), np.sin(heading)]), axis=0)
    follow = np.roll(lead, 3, axis=0) + 0.1 * rng.normal(size=lead.shape)  # 3 steps behind
    res = granger_leadership(lead[10:], follow[10:], 0.25, GrangerConfig(window_s=15, step_s=5))
    assert res.share["a"] > 0.8 and res.share["b"] < 0.1


def test_independent_noise_leads_at_the_false_positive_rate():
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=60 * 400), rng.normal(size=60 * 400)
    cfg = GrangerConfig(window_s=60, step_s=60, max_lag=5, alpha=0.05, ic="bic", null="f", **AS_GIVEN)
    share = granger_leadership(a, b, 1.0, cfg).share
    nominal = 1 - (1 - cfg.alpha) ** 2  # either of two tests rejecting by chance
    # Choosing the lag on the full model's fit lifts each direction's rate from 0.05 to about
    # 0.064 (module docstring): the leader share is about 0.123, sd 0.017 over seeds.
    assert nominal - 0.03 < share["a"] + share["b"] < nominal + 0.08
    assert max(share["a"], share["b"]) < 0.11


# ------------------------------------------------------------------ the shift null

def independent_pairs(phi: float, pairs: int, seed: int = 10) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(ar1(rng, 600, phi), ar1(rng, 600, phi)) for _ in range(pairs)]


def tiled(pairs, **kw) -> list[GrangerResult]:
    """Every pair in 60-sample windows that tile its 600 samples (10 windows), max_lag 5."""
    cfg = GrangerConfig(window_s=60, step_s=60, max_lag=5, velocity="as_given", **kw)
    return [granger_leadership(a, b, 1.0, cfg) for a, b in pairs]


def led_share(results) -> float:
    labels = [x for r in results for x in r.leader]
    return 1 - labels.count(None) / len(labels)


def test_shift_offsets_are_distinct_and_at_least_a_window():
    assert shift_offsets(100, 30, 199).tolist() == list(range(30, 71))  # every one of the 41 available
    sh = shift_offsets(600, 60, 99)
    assert len(sh) == 99 and len(set(sh.tolist())) == 99 and sh.min() == 60 and sh.max() == 540
    assert shift_offsets(119, 60, 99).size == 0
    cfg = GrangerConfig(window_s=60, alpha=0.05)
    assert min_surrogates(0.05) == 20 and min_surrogates(0.03) == 33 and min_surrogates(0.5) == 2
    assert series_samples_needed(cfg, 1.0) == 139 and series_samples_needed(dataclasses.replace(cfg, null="f"), 1.0) == 60
    assert len(shift_offsets(139, 60, 199)) == min_surrogates(0.05)


def test_shift_p_value_is_the_rank_among_a_loop_of_rolled_series():
    rng = np.random.default_rng(11)
    a, b = follower_pair(rng, 150, delay=1, noise=3.0)
    cfg = GrangerConfig(window_s=30, step_s=20, max_lag=3, surrogates=40, **AS_GIVEN)
    res = granger_leadership(a, b, 1.0, cfg)
    shifts = shift_offsets(150, 30, 40)
    for w, start in enumerate(range(0, 121, 20)):
        # The reference: roll the whole cause series, cut the same window, one plain test each.
        y = b[start:start + 30][None]
        obs = granger_direction(y, a[start:start + 30][None], 3, "aic")
        sur = [granger_direction(y, np.roll(a, -int(s))[start:start + 30][None], 3, "aic") for s in shifts]
        p = [d.p_value[0] for d in sur if d.valid[0]]
        expected = (1 + sum(q <= obs.p_value[0] for q in p)) / (1 + len(p))
        assert res.a_to_b.p_value[w] == pytest.approx(expected, rel=1e-12)
        assert res.a_to_b.f_p_value[w] == pytest.approx(obs.p_value[0], rel=1e-12)


def test_shift_null_agrees_with_the_f_test_on_white_noise():
    results = tiled(independent_pairs(0.0, 40), ic="bic", surrogates=99)
    shift_p = np.concatenate([r.a_to_b.p_value for r in results] + [r.b_to_a.p_value for r in results])
    f_p = np.concatenate([r.a_to_b.f_p_value for r in results] + [r.b_to_a.f_p_value for r in results])
    # On white noise the F distribution holds, so ranking among surrogates gives back its p-values
    # (to the surrogates' resolution) and its rejection rate (about 0.06 per direction with BIC).
    assert np.corrcoef(shift_p, f_p)[0, 1] > 0.95
    assert np.mean(np.abs(shift_p - f_p)) < 0.05
    rate_shift, rate_f = np.mean(shift_p < 0.05), np.mean(f_p < 0.05)
    assert 0.025 < rate_shift < 0.075 and abs(rate_shift - rate_f) < 0.03


@pytest.mark.parametrize("phi", [0.9, 0.95])
def test_shift_null_holds_for_persistent_independent_series(phi):
    pairs = independent_pairs(phi, 30)
    plain = led_share(tiled(pairs, ic="bic", null="f"))
    shift = led_share(tiled(pairs, surrogates=99))
    assert plain > 0.18  # the plain test's false leaders: a quarter of the windows (the issue)
    assert shift <= 0.12  # about 2 alpha: each direction at alpha


@pytest.mark.parametrize("lag", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("noise", [0.5, 1.0])
def test_shift_null_finds_a_delayed_noisy_copy(lag, noise):
    rng = np.random.default_rng(lag)
    pairs = []
    for _ in range(6):
        a = ar1(rng, 600 + lag, phi=0.6)
        a /= a.std()  # noise in units of the signal's scale
        pairs.append((a[lag:], a[:-lag] + noise * rng.normal(size=600)))
    results = tiled(pairs, surrogates=99)
    labels = [x for r in results for x in r.leader]
    assert labels.count("a") >= 0.9 * len(labels) and labels.count("b") <= 0.05 * len(labels)


def test_shift_null_needs_a_long_enough_series():
    a, b = follower_pair(np.random.default_rng(12), 200)
    cfg = GrangerConfig(window_s=60, step_s=60, **AS_GIVEN)
    with pytest.raises(ValueError, match=r"fewer than the shift null needs \(139: two windows of 60 and 19 more"):
        granger_leadership(a[:138], b[:138], 1.0, cfg)
    assert len(granger_leadership(a[:139], b[:139], 1.0, cfg).leader) == 2
    assert len(granger_leadership(a[:70], b[:70], 1.0, dataclasses.replace(cfg, null="f")).leader) == 1


def test_exact_copy_without_noise_gives_no_error():
    a = ar1(np.random.default_rng(5), 300)
    res = granger_leadership(a[2:], a[:-2], 1.0, GrangerConfig(window_s=40, step_s=40, **AS_GIVEN))
    assert res.share["a"] == 1.0


def test_velocity_series_modes():
    traj = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [3.0, 2.0]])
    np.testing.assert_allclose(velocity_series(traj, 0.5), [10.0, 0.0, 4.0])
    np.testing.assert_allclose(velocity_series(traj, 0.5, "axis0"), [6.0, 0.0, 0.0])
    np.testing.assert_allclose(velocity_series(traj, 0.5, "axis1"), [8.0, 0.0, -4.0])
    np.testing.assert_allclose(velocity_series(traj[:, 1], 1.0), [4.0, 0.0, 2.0])
    np.testing.assert_allclose(velocity_series(traj[:, 1], 1.0, "axis0"), [4.0, 0.0, -2.0])
    with pytest.raises(ValueError, match="at least 2 columns"):
        velocity_series(traj[:, 1], 1.0, "axis1")
    with pytest.raises(ValueError, match="needs \\(T,\\) series"):
        velocity_series(traj, 1.0, "as_given")


def test_window_times_in_seconds():
    a, b = follower_pair(np.random.default_rng(6), 101)  # 101 positions -> 100 speed samples
    res = granger_leadership(a, b, 0.5, GrangerConfig(window_s=10, step_s=2.5, velocity="axis0"))
    n_windows = (100 - 20) // 5 + 1
    np.testing.assert_allclose(res.start_s, 2.5 * np.arange(n_windows))
    np.testing.assert_allclose(res.end_s - res.start_s, 10.0)
    assert len(res.leader) == n_windows and sum(res.share.values()) == pytest.approx(1.0)


def test_constant_windows_have_no_leader():
    rng = np.random.default_rng(7)
    a, b = follower_pair(rng, 400)
    a[100:200] = 0.0  # a stands still: windows inside have zero variance
    cfg = GrangerConfig(window_s=40, step_s=40, **AS_GIVEN)
    res = granger_leadership(a, b, 1.0, cfg)
    assert res.constant.tolist() == [False, False, False, True, True] + [False] * 5
    for d in (res.a_to_b, res.b_to_a):
        assert not d.valid[res.constant].any() and np.isnan(d.f[res.constant]).all()
    assert [res.leader[i] for i in (3, 4)] == [None, None]
    flat = granger_leadership(np.full(400, 2.0), b, 1.0, cfg)
    assert flat.leader == [None] * 10 and flat.constant.all() and flat.share["none"] == 1.0


def test_leader_rule():
    def stats_(p, s):
        p, s = np.array(p), np.array(s)
        return DirectionStats(np.ones(4, int), s, p, s, np.full(4, 10), ~np.isnan(p))

    ab = stats_([0.01, 0.01, 0.5, 0.01], [0.3, 0.2, 0.1, 0.4])
    ba = stats_([0.5, 0.01, 0.01, 0.01], [0.9, 0.3, 0.2, 0.4])
    assert leader_labels(ab, ba, 0.05) == ["a", "b", "b", None]  # only a, both (b stronger), only b, tie
    assert leader_labels(ab, stats_([np.nan] * 4, [np.nan] * 4), 0.05) == ["a", "a", None, "a"]


def test_config_validation_names_the_values():
    with pytest.raises(ConfigError, match=r"window_s \(5.0 s = 10 samples at dt 0.5 s\) is too short for max_lag \(5\)"):
        GrangerConfig(window_s=5.0, max_lag=5).validate(0.5)
    GrangerConfig(window_s=min_window_samples(5) * 0.5, max_lag=5).validate(0.5)
    with pytest.raises(ConfigError, match="step_s"):
        GrangerConfig(step_s=0.1).validate(1.0)
    with pytest.raises(ConfigError, match="dt"):
        GrangerConfig().validate(0.0)
    with pytest.raises(ConfigError, match="alpha"):
        from_dict(GrangerConfig, {"alpha": 1.5})
    with pytest.raises(ConfigError, match="ic: expected one of"):
        from_dict(GrangerConfig, {"ic": "hqic"})
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(GrangerConfig, {"lags": 3})
    with pytest.raises(ConfigError, match=r"surrogates \(19\) cannot give a p-value under alpha \(0.05\): need at least 20"):
        GrangerConfig(surrogates=19).validate()
    GrangerConfig(surrogates=19, null="f").validate()
    with pytest.raises(ConfigError, match="null: expected one of"):
        from_dict(GrangerConfig, {"null": "phase"})
    with pytest.raises(ConfigError, match="max_lag"):
        granger_leadership(np.zeros(100), np.zeros(100), 1.0, GrangerConfig(window_s=10, max_lag=3))


def test_bad_input_raises_clear_errors():
    cfg = GrangerConfig(window_s=20, step_s=5)
    good = np.random.default_rng(8).normal(size=(100, 2))
    with pytest.raises(ValueError, match=r"differ in shape: \(100, 2\) vs \(99, 2\)"):
        granger_leadership(good, good[:99], 1.0, cfg)
    nan = good.copy()
    nan[17, 1] = np.nan
    with pytest.raises(ValueError, match="traj_b has NaN or inf at step 17"):
        granger_leadership(good, nan, 1.0, cfg)
    with pytest.raises(ValueError, match="19 samples of speed, fewer than one window"):
        granger_leadership(good[:20], good[:20], 1.0, cfg)
    with pytest.raises(ValueError, match="shape"):
        granger_leadership(good[None], good[None], 1.0, cfg)


def test_summarise_leadership_uses_mean_ci():
    rng = np.random.default_rng(9)
    cfg = GrangerConfig(window_s=30, step_s=10, **AS_GIVEN)
    results = [granger_leadership(*follower_pair(rng, 200, noise=n), 1.0, cfg) for n in (0.5, 2.0, 4.0)]
    summary = summarise_leadership(results)
    m, lo, hi = mean_ci([r.share["a"] for r in results])
    assert summary["a"] == {"mean": m, "ci95": [lo, hi]} and set(summary) == {"a", "b", "none"}
    with pytest.raises(ValueError, match="no results"):
        summarise_leadership([])
