"""Tests for remus_control.planners (iCEM, MPPI, colored noise): pure numpy, quadratic scores.

The score -||a - target||^2 has its optimum at a known sequence. Tolerances were measured over
seeds 0..49 (the worst case given in each test) and set with a margin above it; the tests run
seed 0 (and a few seeds where cheap).
"""

from __future__ import annotations

import numpy as np
import pytest

from remus_control.planners import CEM, MPPI, Planner, colored_noise  # noqa: E402

H = 5
#: a target plan inside [-1, 1], different at every step
TARGET = np.array([[0.6, -0.3, 0.2], [0.4, -0.1, 0.0], [0.2, 0.1, -0.2], [0.0, 0.3, -0.4], [-0.2, 0.5, -0.6]])
#: a steep ramp: shifted by one step it differs by 0.4 per entry
RAMP = np.array([[0.8, -0.8, 0.8], [0.4, -0.4, 0.4], [0.0, 0.0, 0.0], [-0.4, 0.4, -0.4], [-0.8, 0.8, -0.8]])


def quadratic(target: np.ndarray):
    def score(a: np.ndarray) -> np.ndarray:
        return -((a - target) ** 2).sum(axis=(1, 2))

    return score


def shifted(plan: np.ndarray) -> np.ndarray:
    return np.concatenate([plan[1:], plan[-1:]])


# ---------------------------------------------------------------------------------------------
# colored noise


@pytest.mark.parametrize("horizon", [1, 2, 15, 16])
@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0])
def test_colored_noise_shape_and_unit_variance(beta, horizon):
    x = colored_noise(beta, (4000, horizon, 3), np.random.default_rng(0))
    assert x.shape == (4000, horizon, 3) and np.all(np.isfinite(x))
    # every time step has unit variance (not just on average): the exact normalisation
    assert np.allclose(x.var(axis=(0, 2)), 1.0, atol=0.06)
    assert abs(x.mean()) < 0.05


def test_colored_noise_lag1_autocorrelation():
    rng = np.random.default_rng(1)
    white, red = colored_noise(0.0, (4000, 15, 3), rng), colored_noise(2.0, (4000, 15, 3), rng)

    def lag1(x):
        return np.mean(x[:, 1:] * x[:, :-1]) / np.mean(x**2)

    assert abs(lag1(white)) < 0.03  # measured ~0.001
    assert lag1(red) > 0.5  # measured ~0.77 at H = 15
    assert 0.1 < lag1(colored_noise(1.0, (4000, 15, 3), rng)) < lag1(red)  # pink in between (~0.47)


def test_colored_noise_rejects_bad_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"shape must have >= 2"):
        colored_noise(1.0, (10,), rng)
    with pytest.raises(ValueError, match=r"noise_beta must be finite, got nan"):
        colored_noise(float("nan"), (3, 4, 2), rng)


# ---------------------------------------------------------------------------------------------
# optimisation


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cem_reaches_the_target(seed):
    score = quadratic(TARGET)
    cem = CEM(H, iterations=10, seed=seed)
    plan = cem.plan(score)
    # worst |plan - target| over seeds 0..49: 0.082 (median 0.058)
    assert plan.shape == (H, 3) and np.abs(plan - TARGET).max() < 0.12
    assert cem.last_return == pytest.approx(score(plan[None])[0])
    nominal = score(np.zeros((1, H, 3)))[0]  # -1.65
    assert cem.last_return > -0.05 > nominal  # worst over seeds: -0.025


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mppi_reaches_the_target(seed):
    score = quadratic(TARGET)
    mppi = MPPI(H, iterations=10, temperature=0.3, seed=seed)
    plan = mppi.plan(score)
    # worst |plan - target| over seeds 0..49: 0.108 (median 0.057)
    assert plan.shape == (H, 3) and np.abs(plan - TARGET).max() < 0.15
    assert mppi.last_return == pytest.approx(score(plan[None])[0])  # the returned plan's own score
    assert mppi.last_return > -0.06 > score(np.zeros((1, H, 3)))[0]  # worst over seeds: -0.026


def test_mppi_defaults_improve_on_the_nominal_in_one_call():
    score = quadratic(TARGET)
    mppi = MPPI(H, seed=0)  # defaults: 1 iteration, noise 0.3, temperature 0.1
    mppi.plan(score)
    assert mppi.last_return > 0.7 * score(np.zeros((1, H, 3)))[0]  # -1.65 -> worst -0.96 over seeds 0..49


def test_cem_best_return_never_gets_worse_over_iterations():
    # the best sequence is carried to every next batch (kept elites), so more iterations never hurt
    score = quadratic(TARGET)
    returns = []
    for iterations in (1, 2, 4):
        cem = CEM(H, iterations=iterations, seed=0)
        cem.plan(score)
        returns.append(cem.last_return)
    assert returns[0] <= returns[1] <= returns[2]


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("planner", ["cem", "mppi"])
def test_the_box_is_respected_and_reached(planner, sign):
    low, high = np.array([0.0, -0.5, -0.2]), np.array([1.0, 0.5, 0.2])
    score = quadratic(np.full((H, 3), 2.0 * sign))  # optimum outside the box: at high (or low)
    p: Planner
    if planner == "cem":
        p = CEM(H, low=low, high=high, iterations=10, seed=0)
    else:
        p = MPPI(H, low=low, high=high, iterations=20, noise_std=0.1, seed=0)
    seen: list[np.ndarray] = []

    def recording(a: np.ndarray) -> np.ndarray:
        seen.append(a.copy())
        return score(a)

    for _ in range(5):  # receding horizon: the target is constant, so the shift does not matter
        plan = p.plan(recording)
        assert np.all(plan >= low) and np.all(plan <= high)
    candidates = np.concatenate(seen)
    assert np.all(candidates >= low) and np.all(candidates <= high)  # every sample clipped
    # worst over seeds 0..49 after 5 calls: CEM 0.0054, MPPI 0.065
    assert np.abs(plan - (high if sign > 0 else low)).max() < (0.02 if planner == "cem" else 0.1)


def test_nan_returns_count_as_worst():
    # NaN wherever the first action is positive: the optimum (0.6) is out of reach, 0 is the best allowed
    target = quadratic(TARGET)

    def score(a: np.ndarray) -> np.ndarray:
        r = target(a)
        r[a[:, 0, 0] > 0] = np.nan
        return r

    for p in (CEM(H, iterations=5, seed=0), MPPI(H, iterations=5, temperature=0.3, seed=0)):
        plan = p.plan(score)
        assert plan[0, 0] <= 1e-12 and np.isfinite(p.last_return)


# ---------------------------------------------------------------------------------------------
# warm start


def test_mppi_warm_start_is_the_shifted_plan():
    score = quadratic(RAMP)
    mppi = MPPI(H, iterations=10, temperature=0.3, seed=0)
    first = mppi.plan(score)
    assert np.array_equal(mppi.mean, shifted(first))
    mppi.noise_std, mppi.iterations = 1e-6, 1
    second = mppi.plan(score)
    assert np.abs(second[:-1] - first[1:]).max() < 1e-4  # second plan's step k = first plan's step k + 1
    assert np.abs(second[:-1] - first[:-1]).mean() > 0.25  # not its step k (ramp: 0.4 a step; worst 0.37)
    mppi.reset()
    assert np.array_equal(mppi.mean, np.zeros((H, 3)))  # the box centre
    assert np.abs(mppi.plan(score)).max() < 1e-4


def test_cem_warm_start_is_the_shifted_mean():
    score = quadratic(RAMP)
    cem = CEM(H, iterations=10, keep_elites=0.0, seed=0)  # no kept elites: only the mean carries over
    first = cem.plan(score)
    warm = cem.mean.copy()
    cem.init_std = cem.min_std = 1e-6
    cem.iterations = 1
    second = cem.plan(score)
    assert np.abs(second - warm).max() < 1e-5  # tiny std: the plan is the warm-start mean
    # the mean is the elites' average, the plan the best elite: worst gap over seeds 0..49: 0.11
    assert np.abs(second[:-1] - first[1:]).max() < 0.15
    assert np.abs(second[:-1] - first[:-1]).mean() > 0.2  # the ramp's 0.4 a step; worst over seeds 0.29
    cem.reset(nominal=[0.5, 0.0, 0.0])
    assert np.array_equal(cem.mean, np.tile([0.5, 0.0, 0.0], (H, 1)))
    assert np.abs(cem.plan(score) - [0.5, 0.0, 0.0]).max() < 1e-4


def test_cem_kept_elites_carry_over_to_the_next_call_and_reset_forgets_them():
    score = quadratic(RAMP)
    cem = CEM(H, iterations=10, keep_elites=1.0, seed=0)
    first = cem.plan(score)
    cem.init_std = cem.min_std = 1e-6
    cem.plan(score)
    # the shifted best elite of the first call is a candidate of the second
    assert cem.last_return >= score(shifted(first)[None])[0]
    cem.reset()
    cem.plan(score)  # only the centre now: kept elites forgotten
    assert cem.last_return == pytest.approx(score(np.zeros((1, H, 3)))[0], abs=1e-4)


def test_nominal_is_clipped_and_is_the_first_mean():
    cem = CEM(H, low=[0.0, -0.5, -0.5], high=[1.0, 0.5, 0.5], nominal=[2.0, 0.0, -0.2])
    assert np.array_equal(cem.mean, np.tile([1.0, 0.0, -0.2], (H, 1)))
    assert MPPI(3, low=[-1.0, 0.0], high=[1.0, 1.0]).mean.shape == (3, 2)  # A from the box
    assert CEM(3, nominal=[0.2, 0.4]).mean.shape == (3, 2)  # scalar box: A from the nominal
    assert CEM(3).mean.shape == (3, 3)  # all scalars: A = 3 (the vehicle's actions)
    with pytest.raises(ValueError, match=r"nominal must be a scalar or \(3,\), got shape \(2,\)"):
        cem.reset(nominal=[0.0, 0.0])


def test_mppi_smoothing_lowpasses_the_plan():
    jagged = quadratic(np.tile([[0.5], [-0.5]], (4, 3))[:7])  # alternating target, H = 7
    plans = {}
    for s in (0.0, 0.8):
        mppi = MPPI(7, iterations=5, temperature=0.3, smoothing=s, seed=0)
        plans[s] = mppi.plan(jagged)
        assert mppi.last_return == pytest.approx(jagged(plans[s][None])[0])
    variation = {s: np.abs(np.diff(plan, axis=0)).sum() for s, plan in plans.items()}
    assert variation[0.8] < 0.5 * variation[0.0]  # ratio <= 0.065 over seeds 0..49


# ---------------------------------------------------------------------------------------------
# determinism, evaluations


@pytest.mark.parametrize("cls", [CEM, MPPI])
def test_deterministic_for_a_seed(cls):
    score = quadratic(TARGET)

    def two_plans(seed):
        p = cls(H, seed=seed)
        return np.stack([p.plan(score), p.plan(score)])

    assert np.array_equal(two_plans(3), two_plans(3))
    assert np.array_equal(two_plans(np.random.default_rng(3)), two_plans(np.random.default_rng(3)))
    assert not np.allclose(two_plans(3), two_plans(4))


@pytest.mark.parametrize(
    "cls, kwargs, expected",
    [
        (CEM, dict(candidates=64, iterations=3), 64 * 3),  # mean + kept elites + fresh fill each batch
        (CEM, dict(candidates=10, elites=10, keep_elites=1.0, iterations=2), 10 * 2),  # kept capped
        (CEM, dict(candidates=1, elites=1, iterations=4), 4),  # only the mean
        (MPPI, dict(candidates=64, iterations=3), 64 * 3 + 1),  # + the final plan's re-evaluation
    ],
)
def test_evaluations_count_the_scored_sequences(cls, kwargs, expected):
    calls = []

    def score(a: np.ndarray) -> np.ndarray:
        calls.append(len(a))
        return quadratic(TARGET)(a)

    p = cls(H, **kwargs, seed=0)
    for _ in range(2):  # the second call has shifted elites to carry
        calls.clear()
        p.plan(score)
        assert p.evaluations == sum(calls) == expected


# ---------------------------------------------------------------------------------------------
# errors


@pytest.mark.parametrize(
    "cls, kwargs, match",
    [
        (CEM, dict(horizon=0), r"horizon must be an integer >= 1, got 0"),
        (MPPI, dict(horizon=2.5), r"horizon must be an integer >= 1, got 2.5"),
        (CEM, dict(candidates=0), r"candidates must be an integer >= 1, got 0"),
        (MPPI, dict(candidates=True), r"candidates must be an integer >= 1, got True"),
        (CEM, dict(elites=0), r"elites must be an integer >= 1, got 0"),
        (CEM, dict(candidates=8, elites=9), r"elites must be <= candidates \(8\), got 9"),
        (CEM, dict(iterations=0), r"iterations must be an integer >= 1, got 0"),
        (MPPI, dict(iterations=0), r"iterations must be an integer >= 1, got 0"),
        (CEM, dict(init_std=0.0), r"init_std must be in \(0.0, inf\), got 0.0"),
        (CEM, dict(min_std=-0.1), r"min_std must be in \(0.0, inf\), got -0.1"),
        (MPPI, dict(noise_std=0.0), r"noise_std must be in \(0.0, inf\), got 0.0"),
        (CEM, dict(alpha=1.0), r"alpha must be in \[0.0, 1.0\), got 1.0"),
        (CEM, dict(keep_elites=1.5), r"keep_elites must be in \[0.0, 1.0\], got 1.5"),
        (CEM, dict(noise_beta=float("inf")), r"noise_beta must be in .*, got inf"),
        (MPPI, dict(temperature=0.0), r"temperature must be in \(0.0, inf\), got 0.0"),
        (MPPI, dict(temperature=float("nan")), r"temperature must be in .*, got nan"),
        (MPPI, dict(smoothing=1.0), r"smoothing must be in \[0.0, 1.0\), got 1.0"),
        (CEM, dict(low=0.5, high=0.0), r"low <= high .*low=\[0.5 0.5 0.5\], high=\[0. 0. 0.\]"),
        (MPPI, dict(low=[-1.0, -1.0], high=[1.0, 1.0, 1.0]), r"low, high and nominal .*\(2,\), \(3,\)"),
        (CEM, dict(low=[-1.0] * 3, nominal=[0.0, 0.0]), r"low, high and nominal .*\(3,\), \(\), \(2,\)"),
        (MPPI, dict(nominal=[0.0, np.nan, 0.0]), r"nominal must be finite"),
    ],
)
def test_bad_parameters_name_themselves(cls, kwargs, match):
    kwargs = {"horizon": H, **kwargs}
    with pytest.raises(ValueError, match=match):
        cls(**kwargs)


@pytest.mark.parametrize("cls", [CEM, MPPI])
def test_bad_score_outputs(cls):
    p = cls(H, candidates=16, elites=4, seed=0) if cls is CEM else cls(H, candidates=16, seed=0)
    with pytest.raises(ValueError, match=r"score returned shape \(16, 1\), expected \(16,\)"):
        p.plan(lambda a: np.zeros((len(a), 1)))
    with pytest.raises(ValueError, match=r"score returned shape \(\), expected \(16,\)"):
        p.plan(lambda a: np.float64(0.0))
    with pytest.raises(ValueError, match=r"every candidate scored non-finite"):
        p.plan(lambda a: np.full(len(a), np.nan))
    with pytest.raises(ValueError, match=r"every candidate scored non-finite"):
        p.plan(lambda a: np.full(len(a), -np.inf))
    with pytest.raises(ValueError, match=r"score returned \+inf"):
        p.plan(lambda a: np.where(np.arange(len(a)) == 3, np.inf, 0.0))


# ---------------------------------------------------------------------------------------------
# the rate limit (max_step)


@pytest.mark.parametrize("cls", [CEM, MPPI])
def test_rate_limit_bounds_every_scored_and_returned_step(cls):
    """Every candidate scored and every plan returned changes by at most max_step per step, from
    the nominal at first and from the previous plan's first action after it; the free propeller
    dimension (inf) reaches a far target at once."""
    step = np.array([np.inf, 0.1, 0.05])
    kwargs = dict(elites=4) if cls is CEM else {}
    p = cls(H, candidates=32, iterations=2, seed=0, max_step=step, nominal=[0.0, 0.0, 0.0], **kwargs)
    seen = []
    target = np.tile([0.9, 0.9, -0.9], (H, 1))

    def score(a):
        seen.append(a.copy())
        return quadratic(target)(a)

    anchors = [np.zeros(3)]
    for _ in range(3):
        plan = p.plan(score)
        anchors.append(plan[0])
        for a in [plan[None], *seen]:
            steps = np.diff(np.concatenate([np.broadcast_to(anchors[-2], (len(a), 1, 3)), a], axis=1), axis=1)
            assert np.all(np.abs(steps[..., 1:]) <= step[1:] + 1e-12)
        seen.clear()
    assert abs(plan[0, 0] - 0.9) < 0.3  # the free dimension moves far in one step
    assert np.all(np.abs(plan[:, 1:]) <= 0.1 * 4 * H)  # bounded: at most 4 plans' worth of steps
    np.testing.assert_allclose(p.anchor, plan[0])
    p.reset()
    np.testing.assert_array_equal(p.anchor, p.nominal)


def test_rate_limit_is_off_by_default_and_checked():
    assert CEM(H).max_step is None and MPPI(H).max_step is None
    np.testing.assert_array_equal(CEM(H, max_step=0.2).max_step, [0.2, 0.2, 0.2])
    for bad in (0.0, -1.0, float("nan"), [0.1, 0.1]):
        with pytest.raises(ValueError, match=r"max_step must be None or > 0"):
            CEM(H, max_step=bad)
