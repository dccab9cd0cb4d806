"""The belief kernels: closed forms, bounds, properties, numpy/torch agreement."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hmars_rl.errors import ConfigError
from hmars_rl.world import belief as bel

probs = st.floats(0.0, 1.0, allow_nan=False)


def closed_form(p: float, positive: bool, pd: float, pfa: float) -> float:
    """DESIGN.md section 3, written out."""
    if positive:
        return pd * p / (pd * p + pfa * (1 - p))
    return (1 - pd) * p / ((1 - pd) * p + (1 - pfa) * (1 - p))


@pytest.mark.parametrize("p", [0.01, 0.1, 0.5, 0.9, 0.999])
@pytest.mark.parametrize("positive", [True, False])
@pytest.mark.parametrize("pd,pfa", [(0.99, 0.10), (0.9, 0.05), (0.6, 0.4)])
def test_posterior_matches_closed_form(p, positive, pd, pfa):
    got = bel.posterior(np.array([p]), np.array([positive]), pd, pfa)[0]
    assert got == pytest.approx(closed_form(p, positive, pd, pfa), rel=1e-12, abs=1e-12)


def test_mars_drone_values_by_hand():
    # pd = 0.99, pfa = 0.10, p = 0.5: positive -> 0.99 / 1.09, negative -> 0.01 / 0.91.
    p = np.array([0.5, 0.5])
    out = bel.posterior(p, np.array([True, False]), 0.99, 0.10)
    assert out[0] == pytest.approx(0.99 / 1.09)
    assert out[1] == pytest.approx(0.01 / 0.91)


def test_certain_values_are_kept_and_impossible_readings_keep_p():
    p = np.array([0.0, 1.0, 0.0, 1.0])
    assert np.array_equal(bel.posterior(p, np.array([True, True, False, False]), 0.9, 0.1), p)
    # pd == 1: a negative reading proves absence; of a certain mine it is impossible (p kept).
    assert bel.posterior(np.array([0.3]), np.array([False]), 1.0, 0.1)[0] == 0.0
    assert bel.posterior(np.array([1.0]), np.array([False]), 1.0, 0.1)[0] == 1.0
    # pfa == 0: a positive reading proves presence.
    assert bel.posterior(np.array([0.3]), np.array([True]), 0.9, 0.0)[0] == 1.0


@settings(max_examples=300, deadline=None)
@given(p=probs, positive=st.booleans(), pd=probs, pfa=probs)
def test_update_never_leaves_unit_interval(p, positive, pd, pfa):
    out = bel.posterior(np.array([p]), np.array([positive]), pd, pfa)[0]
    assert 0.0 <= out <= 1.0


@settings(max_examples=100, deadline=None)
@given(p=st.floats(0.01, 0.99), pd=st.floats(0.55, 1.0), pfa=st.floats(0.0, 0.45))
def test_repeated_negative_readings_drive_a_cell_to_zero(p, pd, pfa):
    x = np.array([p])
    history = []
    for _ in range(60):
        x = bel.posterior(x, np.array([False]), pd, pfa)
        history.append(x[0])
    assert all(b <= a + 1e-15 for a, b in zip(history, history[1:]))  # monotone
    assert history[-1] < 1e-3


@settings(max_examples=100, deadline=None)
@given(p=st.floats(0.01, 0.99), readings=st.lists(st.booleans(), min_size=1, max_size=6),
       pd=st.floats(0.55, 0.99), pfa=st.floats(0.01, 0.45))
def test_summed_log_odds_equal_sequential_updates(p, readings, pd, pfa):
    seq = np.array([p])
    for r in readings:
        seq = bel.posterior(seq, np.array([r]), pd, pfa, limit=None)
    total = sum(float(bel.reading_log_odds(np.array(r), pd, pfa)) for r in readings)
    fused = bel.apply_log_odds(np.array([p]), total, limit=None)
    assert fused[0] == pytest.approx(seq[0], rel=1e-9, abs=1e-12)


def test_noisy_evidence_never_makes_a_float32_cell_certain():
    x = torch.tensor([0.5])
    for _ in range(40):
        x = bel.posterior(x, torch.tensor([True]), 0.99, 0.10)
    assert 0.999 < float(x) < 1.0
    y = bel.posterior(x, torch.tensor([False]), 0.99, 0.10)
    assert float(y) < float(x)  # the cell can still recover
    # Without the limit float32 saturates at exactly 1 and a miss can no longer lower it.
    z = torch.tensor([0.5])
    for _ in range(40):
        z = bel.posterior(z, torch.tensor([True]), 0.99, 0.10, limit=None)
    assert float(z) == 1.0


def test_entropy_closed_form_and_bounds():
    p = np.array([0.0, 0.5, 1.0, 0.25])
    h = bel.binary_entropy(p)
    assert h[0] == 0 and h[2] == 0
    assert h[1] == pytest.approx(math.log(2))
    assert h[3] == pytest.approx(-(0.25 * math.log(0.25) + 0.75 * math.log(0.75)))
    grid = np.linspace(0, 1, 1001)
    assert (bel.binary_entropy(grid) <= math.log(2) + 1e-12).all()


@pytest.mark.parametrize("pd, pfa", [(0.99, 0.10), (0.9, 0.05), (1.0, 0.2), (0.8, 0.0)])
def test_expected_entropy_reduction_is_nonnegative_and_matches_definition(pd, pfa):
    """The kernel's mutual-information form equals the definition, H(p) minus the expected
    posterior entropy, written out cell by cell with the closed-form posteriors."""
    p = np.linspace(0, 1, 101)
    red = bel.expected_entropy_reduction(p, pd, pfa)
    assert (red >= -1e-12).all()
    h = lambda x: bel.binary_entropy(np.array([x]))[0]  # noqa: E731
    for i in range(1, 100):
        pos = pd * p[i] + pfa * (1 - p[i])
        ref = h(p[i]) - pos * h(closed_form(p[i], True, pd, pfa)) - (1 - pos) * h(closed_form(p[i], False, pd, pfa))
        assert red[i] == pytest.approx(ref, abs=1e-12)
    assert red[0] == 0 and red[-1] == 0  # nothing to learn about a certain cell
    certain = torch.tensor([0.0, 1.0])
    assert torch.equal(bel.expected_entropy_reduction(certain, pd, pfa), torch.zeros(2))  # in float32 too
    assert np.allclose(bel.expected_entropy_reduction(p, 0.5, 0.5), 0)  # uninformative sensor


def test_expected_entropy_reduction_in_float32_stays_near_float64():
    """The simulator runs the kernel in float32; the mutual-information form subtracts nearly
    equal entropies, so check its rounding against the float64 value on skewed beliefs."""
    rng = np.random.default_rng(3)
    p = np.concatenate([rng.random(5000), rng.random(5000) ** 8, [1e-7, 1 - 1e-7]])
    for pd, pfa in ((0.99, 0.10), (0.9, 0.05)):
        ref = bel.expected_entropy_reduction(p, pd, pfa)
        got = bel.expected_entropy_reduction(torch.tensor(p, dtype=torch.float32), pd, pfa).double().numpy()
        assert np.abs(got - ref).max() < 1e-6


def test_torch_entropy_is_the_xlogy_form_bit_for_bit():
    """The torch branch uses ``entr`` for speed; it must give the xlogy form's numbers exactly, so
    that runs before and after the change are the same runs."""
    from torch.special import xlogy

    for dtype in (torch.float32, torch.float64):
        p = torch.rand(10_000, generator=torch.Generator().manual_seed(0), dtype=dtype)
        p[:3], p[3:6] = 0.0, 1.0
        q = 1 - p
        assert torch.equal(bel.binary_entropy(p), -(xlogy(p, p) + xlogy(q, q)))


def test_numpy_and_torch_kernels_agree():
    rng = np.random.default_rng(0)
    p = rng.random(500)
    pos = rng.random(500) < 0.5
    pt, post = torch.tensor(p), torch.tensor(pos)
    assert np.allclose(bel.posterior(pt, post, 0.9, 0.05).numpy(), bel.posterior(p, pos, 0.9, 0.05))
    assert np.allclose(bel.binary_entropy(pt).numpy(), bel.binary_entropy(p))
    assert np.allclose(bel.expected_entropy_reduction(pt, 0.9, 0.05).numpy(), bel.expected_entropy_reduction(p, 0.9, 0.05))


def test_footprint_offsets_are_the_euclidean_disc():
    offs = bel.footprint_offsets(2.0)
    ref = {(r, c) for r in range(-3, 4) for c in range(-3, 4) if r * r + c * c <= 4}
    assert set(map(tuple, offs.tolist())) == ref
    assert tuple(offs[0]) == (0, 0)
    assert len(bel.footprint_offsets(0)) == 1
    with pytest.raises(ConfigError):
        bel.footprint_offsets(-1)


def test_line_of_sight_hides_cells_behind_a_wall():
    free = np.ones((7, 7), dtype=bool)
    free[3, 4] = False  # a wall cell east of the centre
    seen = {tuple(c) for c in bel.visible_cells(free, 3, 3, 3, line_of_sight=True).tolist()}
    assert (3, 5) not in seen and (3, 6) not in seen  # behind the wall
    assert (3, 4) not in seen  # the wall itself is not a searchable cell
    assert (3, 2) in seen and (0, 3) in seen
    blind = {tuple(c) for c in bel.visible_cells(free, 3, 3, 3, line_of_sight=False).tolist()}
    assert (3, 5) in blind


def test_priors_sum_to_the_target_count_and_stay_probabilities():
    free = np.ones((30, 40), dtype=bool)
    free[10:20, 5:15] = False
    rng = np.random.default_rng(0)
    for p in (bel.uniform_prior(free, 8),
              bel.hotspot_prior(free, 8, n_hotspots=3, sigma=2.0, floor=0.05, rng=rng),
              bel.image_prior(free, rng.random(free.shape), 8)):
        assert p.sum() == pytest.approx(8, rel=1e-6)
        assert (p >= 0).all() and (p <= 1).all()
        assert (p[~free] == 0).all()
    # A very peaked prior saturates at 1 instead of exceeding it.
    peaked = bel.hotspot_prior(free, 20, n_hotspots=1, sigma=0.5, floor=0.0, rng=rng)
    assert peaked.max() == pytest.approx(1.0) and peaked.sum() == pytest.approx(20, rel=1e-6)


def test_prior_errors_name_the_field():
    free = np.ones((4, 4), dtype=bool)
    with pytest.raises(ConfigError, match="n_targets"):
        bel.uniform_prior(free, 17)
    with pytest.raises(ConfigError, match="prior_image"):
        bel.image_prior(free, np.ones((3, 4)), 2)
    with pytest.raises(ConfigError, match="pd"):
        bel.check_sensor(1.5, 0.1)
