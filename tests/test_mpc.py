"""Model-based control (:mod:`remus_control`): the objective, the backends, the inner loop, the MPC.

- :class:`TrackingObjective`: every term by hand on tiny hand-made trajectories (C = 2, H = 3),
  each weight alone, then all together; the validation of every field;
- :class:`History`: the lag window (padding before the start, the newest ``keep``, oldest first);
- :class:`TrueModel`: its predictions *are* ``Remus100-v0`` stepped with the same actions (with
  and without the inner loop, in still water and in a current); ``alive`` follows the task's
  envelope and stays False once left; the command box is the whole actuator range;
- :func:`surrogates.rollout.rollout` with ``inner_loop``, and :class:`SurrogateModel` on tiny
  trained models (a grey-box model under the true parameters, whose predictions are the
  physics', and an exact GP with two velocity and three command lags, whose window matters);
- :class:`RateDamping`: its values, its sign (it damps the body rates on the true model), its
  validation;
- :class:`MPC` / :func:`make_mpc`: a 60 s closed-loop episode on the true model, what one
  control period records and returns, the command box of a surrogate, bad inputs.

Budgets are tiny (two 60 s control records at 0.5 s, a few L-BFGS-B iterations; a planner of
64 candidates x 12 steps x 2 iterations): the file runs in a few seconds.
"""

from __future__ import annotations

import math
import re

import gymnasium as gym
import numpy as np
import pytest

import remus_env  # noqa: F401  (registers Remus100-v0)
from remus_control.backends import History, Prediction, SurrogateModel, TrueModel
from remus_control.episode import run_episode
from remus_control.feedback import RateDamping
from remus_control.mpc import MPC, RATE_DAMPING, make_mpc
from remus_control.objective import TrackingObjective, huber
from remus_control.planners import CEM, MPPI
from remus_control.schedules import quick_schedule
from remus_env.params import resolve_params
from remus_env.simulator import Remus100Simulator, default_state
from remus_env.state import PSI, THETA, Q, R, U, W, Z
from remus_env.tasks import wrap_angle

DEG = math.pi / 180.0
DT = 0.5
P = resolve_params(None)
CRUISE = np.array([1500.0, 0.0, 0.0])
#: tiny budgets of the exact residual GP (as tests/test_planning_surrogate.py)
GREYBOX_BUDGET = {"inference": "exact", "max_iter": 5, "max_iter_independent": 8}
#: the objective's weights (all >= 0) and the fields that must be > 0
WEIGHTS = ("w_depth", "w_heading", "w_speed", "pitch_weight", "rate_weight", "effort_weight", "uncertainty_weight",
           "terminal_cost")
POSITIVE = ("depth_scale", "heading_scale", "speed_scale", "pitch_limit")


def only(**kwargs: float) -> TrackingObjective:
    """An objective with every weight 0 except those given (scales and limit at their defaults unless given)."""
    return TrackingObjective(**{**{w: 0.0 for w in WEIGHTS}, **kwargs})


def mapping() -> Remus100Simulator:
    """The default normalised <-> physical action mapping."""
    return Remus100Simulator(1, DT)


def started(state: np.ndarray, command: np.ndarray = CRUISE) -> History:
    h = History()
    h.start(state, command)
    return h


def candidates(C: int, H: int, seed: int = 0, spread: float = 0.3) -> np.ndarray:
    """C smooth-ish random sequences around cruise, float32-representable (the env's action dtype)."""
    rng = np.random.default_rng(seed)
    a = np.array([0.5, 0.0, 0.0]) + spread * np.cumsum(rng.standard_normal((C, H, 3)), axis=1) / np.sqrt(H)
    return np.clip(a, -1.0, 1.0).astype(np.float32).astype(np.float64)


# ============================================================================= 1. TrackingObjective
SP = np.array([20.0, 30 * DEG, 1.5])  # [depth m, heading rad, speed m/s]


def level(C: int = 2, H: int = 3) -> np.ndarray:
    """States (C, H, 12) exactly at the set-point, level."""
    s = np.zeros((C, H, 12))
    s[..., Z], s[..., PSI], s[..., U] = SP[0], SP[1], SP[2]
    return s


ALIVE = np.ones((2, 3), dtype=bool)
NO_ACTIONS = np.zeros((2, 3, 3))


def test_huber_is_quadratic_inside_one_and_linear_beyond() -> None:
    e = np.array([0.0, 0.5, -0.5, 0.999, 1.0, 2.0, -3.0, 10.0])
    np.testing.assert_allclose(huber(e), [0.0, 0.25, 0.25, 0.999 ** 2, 1.0, 3.0, 5.0, 19.0], rtol=1e-15)
    # continuous value and slope at |e| = 1
    eps = 1e-7
    assert huber(np.array([1 - eps]))[0] == pytest.approx(huber(np.array([1 + eps]))[0], abs=1e-6)
    slope_in = (huber(np.array([1 - eps])) - huber(np.array([1 - 2 * eps])))[0] / eps
    slope_out = (huber(np.array([1 + 2 * eps])) - huber(np.array([1 + eps])))[0] / eps
    assert slope_in == pytest.approx(2.0, rel=1e-5) and slope_out == pytest.approx(2.0, rel=1e-5)


def test_objective_at_the_setpoint_costs_nothing() -> None:
    np.testing.assert_array_equal(TrackingObjective().step_costs(level(), ALIVE, NO_ACTIONS, np.zeros(3), SP), 0.0)


@pytest.mark.parametrize("name, index, scale_name, scale", [("w_depth", Z, "depth_scale", 2.0),
                                                            ("w_speed", U, "speed_scale", 0.2)])
def test_depth_and_speed_terms_are_huber_of_the_scaled_error(name, index, scale_name, scale) -> None:
    s = level()
    # errors of 0.5, 3 and -1 scales (candidate 0), -0.25, 0, 1.5 scales (candidate 1)
    errors = np.array([[0.5, 3.0, -1.0], [-0.25, 0.0, 1.5]])
    s[..., index] += errors * scale
    obj = only(**{name: 1.7, scale_name: scale})
    want = 1.7 * np.array([[0.25, 5.0, 1.0], [0.0625, 0.0, 2.0]])
    np.testing.assert_allclose(obj.step_costs(s, ALIVE, NO_ACTIONS, np.zeros(3), SP), want, rtol=1e-12, atol=1e-12)


def test_heading_term_wraps_the_error() -> None:
    s = level()
    # +5 deg, -20 deg (as +340), -5 deg (as +355 + one turn) | -10 deg, +350 deg, 360 deg (0)
    offsets = np.array([[5.0, 340.0, 355.0 + 360.0], [-10.0, 350.0, 360.0]]) * DEG
    s[..., PSI] += offsets
    obj = only(w_heading=2.0, heading_scale=10 * DEG)
    want = 2.0 * np.array([[0.25, 3.0, 0.25], [1.0, 1.0, 0.0]])
    cost = obj.step_costs(s, ALIVE, NO_ACTIONS, np.zeros(3), SP)
    np.testing.assert_allclose(cost, want, rtol=1e-9, atol=1e-12)
    assert cost[1, 1] == pytest.approx(cost[1, 0], rel=1e-12)  # 350 deg costs like -10 deg
    # inside one scale the cost is quadratic: 355 deg (-5 deg) costs a quarter of -10 deg
    one = s[:1, :1].copy()
    one[..., PSI] = SP[1] + 355 * DEG
    assert obj.step_costs(one, ALIVE[:1, :1], NO_ACTIONS[:1, :1], np.zeros(3), SP)[0, 0] == pytest.approx(0.5)


def test_soft_pitch_limit_costs_per_degree_beyond_it() -> None:
    s = level()
    s[..., THETA] = np.array([[0.0, 14.0, 20.0], [-20.0, -15.0, 45.0]]) * DEG
    cost = only(pitch_weight=0.5).step_costs(s, ALIVE, NO_ACTIONS, np.zeros(3), SP)  # limit 15 deg
    np.testing.assert_allclose(cost, 0.5 * np.array([[0.0, 0.0, 5.0], [5.0, 0.0, 30.0]]), rtol=1e-9, atol=1e-12)
    cost = only(pitch_weight=1.0, pitch_limit=10 * DEG).step_costs(s, ALIVE, NO_ACTIONS, np.zeros(3), SP)
    np.testing.assert_allclose(cost, [[0.0, 4.0, 10.0], [10.0, 5.0, 35.0]], rtol=1e-9, atol=1e-12)


def test_rate_term_includes_the_step_from_previous() -> None:
    previous = np.array([0.5, 0.0, 0.0])
    a = np.array([[[0.5, 0.2, 0.0], [0.7, 0.2, -0.3], [0.7, 0.2, -0.3]],
                  [[0.5, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.5, 1.0, 1.0]]])
    cost = only(rate_weight=0.3).step_costs(level(), ALIVE, a, previous, SP)
    np.testing.assert_allclose(cost, 0.3 * np.array([[0.04, 0.04 + 0.09, 0.0], [0.0, 0.0, 3.0]]), rtol=1e-12)
    # another previous changes the first step only
    cost2 = only(rate_weight=0.3).step_costs(level(), ALIVE, a, np.array([0.0, 0.0, 0.0]), SP)
    np.testing.assert_allclose(cost2[:, 1:], cost[:, 1:], rtol=0, atol=0)
    np.testing.assert_allclose(cost2[:, 0], 0.3 * np.array([0.25 + 0.04, 0.25]), rtol=1e-12)


def test_effort_term_is_the_fins_only() -> None:
    a = np.array([[[1.0, 0.2, 0.0], [-1.0, 0.0, -0.4], [0.0, 1.0, 1.0]],
                  [[0.3, 0.0, 0.0], [0.0, -0.5, 0.5], [0.9, 0.0, 0.0]]])
    cost = only(effort_weight=0.05).step_costs(level(), ALIVE, a, a[0, 0], SP)
    want = 0.05 * 0.5 * np.array([[0.04, 0.16, 2.0], [0.0, 0.5, 0.0]])
    np.testing.assert_allclose(cost, want, rtol=1e-12, atol=1e-15)


def test_uncertainty_term_only_with_a_std_and_a_weight() -> None:
    std = np.zeros((2, 3, 6))
    std[0, 0] = [0.1, 0.2, 0.3, 0.0, 0.0, 0.6]  # mean 0.2
    std[1, 2] = 1.2  # mean 1.2
    want = 2.0 * np.array([[0.2, 0.0, 0.0], [0.0, 0.0, 1.2]])
    np.testing.assert_allclose(only(uncertainty_weight=2.0).step_costs(level(), ALIVE, NO_ACTIONS, np.zeros(3), SP,
                                                                     std), want, rtol=1e-12)
    # no std: no term; no weight: no term
    np.testing.assert_array_equal(only(uncertainty_weight=2.0).step_costs(level(), ALIVE, NO_ACTIONS, np.zeros(3), SP),
                                  0.0)
    np.testing.assert_array_equal(TrackingObjective().step_costs(level(), ALIVE, NO_ACTIONS, np.zeros(3), SP, std), 0.0)


def test_terminal_cost_for_steps_outside_the_envelope_and_nan_states() -> None:
    s = level()
    s[0, 1:, Z] = -1.0  # surfaced from step 1 on (the backend says so in alive)
    s[1, 1, :] = np.nan  # a blown-up prediction, still flagged alive
    s[1, 2, PSI] = np.inf
    alive = np.array([[True, False, False], [True, True, True]])
    obj = only(w_depth=1.0, w_heading=1.0, terminal_cost=100.0)
    with np.errstate(invalid="ignore"):  # wrap(inf) is NaN
        cost = obj.step_costs(s, alive, NO_ACTIONS, np.zeros(3), SP)
    np.testing.assert_allclose(cost, [[0.0, 100.0, 100.0], [0.0, 100.0, 100.0]], rtol=0, atol=0)
    # the terminal cost replaces the state terms (however large), not the action terms
    a = np.zeros((2, 3, 3))
    a[0, 1] = [0.0, 1.0, 0.0]
    obj = only(w_depth=1.0, terminal_cost=100.0, rate_weight=1.0, effort_weight=1.0)
    with np.errstate(invalid="ignore"):
        cost = obj.step_costs(s, alive, a, np.zeros(3), SP)
    np.testing.assert_allclose(cost[0], [0.0, 100.0 + 1.0 + 0.5, 100.0 + 1.0], rtol=1e-12)
    # a NaN std of an alive step is terminal too
    std = np.zeros((2, 3, 6))
    std[0, 0, 3] = np.nan
    cost = only(uncertainty_weight=1.0, terminal_cost=7.0).step_costs(level(), ALIVE, NO_ACTIONS, np.zeros(3), SP, std)
    np.testing.assert_allclose(cost, [[7.0, 0.0, 0.0], [0.0, 0.0, 0.0]], rtol=0, atol=0)


def test_all_terms_together_and_returns_are_minus_the_sum() -> None:
    s = level()
    s[0, :, Z] += [0.5, 3.0, 0.0]
    s[0, :, PSI] += np.array([5.0, 340.0, 0.0]) * DEG
    s[0, :, U] += [0.05, -0.3, 0.0]
    s[0, :, THETA] = np.array([0.0, 20.0, -16.0]) * DEG
    s[1, 2] = np.nan
    alive = np.array([[True, True, True], [True, True, False]])
    a = np.array([[[0.5, 0.2, 0.0], [0.7, 0.2, -0.3], [0.7, 0.2, -0.3]],
                  [[0.5, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.5, 1.0, 1.0]]])
    previous = np.array([0.5, 0.0, 0.0])
    std = np.full((2, 3, 6), 0.1)
    obj = TrackingObjective(depth_scale=1.0, w_depth=2.0, w_heading=3.0, w_speed=0.5, pitch_weight=0.7,
                            rate_weight=0.3, effort_weight=0.05, uncertainty_weight=4.0, terminal_cost=50.0)
    depth = 2.0 * np.array([[0.25, 5.0, 0.0], [0.0, 0.0, 0.0]])
    heading = 3.0 * np.array([[0.25, 3.0, 0.0], [0.0, 0.0, 0.0]])
    speed = 0.5 * np.array([[0.25, 5.0, 0.0], [0.0, 0.0, 0.0]])
    pitch = 0.7 * np.array([[0.0, 5.0, 1.0], [0.0, 0.0, 0.0]])
    unc = 4.0 * 0.1 * np.ones((2, 3))
    rate = 0.3 * np.array([[0.04, 0.13, 0.0], [0.0, 0.0, 3.0]])
    effort = 0.05 * 0.5 * np.array([[0.04, 0.13, 0.13], [0.0, 0.0, 2.0]])
    want = depth + heading + speed + pitch + unc + rate + effort
    want[1, 2] = 50.0 + rate[1, 2] + effort[1, 2]
    cost = obj.step_costs(s, alive, a, previous, SP, std)
    np.testing.assert_allclose(cost, want, rtol=1e-9)
    np.testing.assert_allclose(obj.returns(s, alive, a, previous, SP, std), -want.sum(axis=1), rtol=1e-12)
    assert TrackingObjective(**obj.to_dict()) == obj


@pytest.mark.parametrize("name", WEIGHTS + POSITIVE)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, -1.0, True, "1.0", None])
def test_objective_rejects_bad_fields_naming_them(name, value) -> None:
    with pytest.raises(ValueError, match=rf"TrackingObjective\.{name} must be"):
        TrackingObjective(**{name: value})


@pytest.mark.parametrize("name", POSITIVE)
def test_objective_scales_must_be_positive(name) -> None:
    with pytest.raises(ValueError, match=rf"TrackingObjective\.{name} must be > 0, got 0"):
        TrackingObjective(**{name: 0.0})


def test_objective_weights_may_be_zero() -> None:
    obj = only()
    assert all(getattr(obj, w) == 0.0 for w in WEIGHTS)
    assert TrackingObjective(w_depth=2, terminal_cost=0).w_depth == 2  # ints are numbers


#: both validators use remus_env.numbers.finite_real (as autopilot.py and schedules.py)
@pytest.mark.parametrize("make", [lambda v: TrackingObjective(w_depth=v), lambda v: RateDamping(k_r=v)])
def test_huge_integer_is_a_value_error(make) -> None:
    with pytest.raises(ValueError, match=r"\.(w_depth|k_r) must be"):
        make(10 ** 400)


@pytest.mark.parametrize("make, field", [(lambda v: TrackingObjective(w_depth=v), "w_depth"),
                                         (lambda v: RateDamping(k_r=v), "k_r")])
@pytest.mark.parametrize("value", [np.float32(0.5), np.int64(2)])
def test_numpy_numbers_are_accepted(make, field, value) -> None:
    assert getattr(make(value), field) == value


# ============================================================================= 2. History
def test_history_window_pads_before_the_start_oldest_first() -> None:
    s = [np.full(12, float(k)) for k in range(4)]
    c = [np.array([1000.0 + k, 0.01 * k, -0.01 * k]) for k in range(4)]
    h = History()
    h.start(s[0], c[0])
    w = h.window(3, 2)
    np.testing.assert_array_equal(w["states"], [s[0]] * 3)
    np.testing.assert_array_equal(w["commands"], [c[0]] * 2)
    assert w["states"].shape == (3, 12) and w["commands"].shape == (2, 3)
    h.append(s[1], c[1])
    h.append(s[2], c[2])
    w = h.window(4, 4)
    np.testing.assert_array_equal(w["states"], [s[0], s[0], s[1], s[2]])
    np.testing.assert_array_equal(w["commands"], [c[0], c[0], c[1], c[2]])
    w = h.window(2, 1)
    np.testing.assert_array_equal(w["states"], [s[1], s[2]])
    np.testing.assert_array_equal(w["commands"], [c[2]])
    w = h.window(1, 0)  # a model without command history
    np.testing.assert_array_equal(w["states"], [s[2]])
    assert w["commands"].shape == (0, 3)


def test_history_keeps_the_newest_and_copies() -> None:
    h = History(keep=3)
    first = np.zeros(12)
    h.start(first, CRUISE)
    first[:] = 99.0  # the history holds its own copy
    assert h.states[0][0] == 0.0 and h.states[0].dtype == np.float64
    for k in range(1, 6):
        h.append(np.full(12, float(k)), np.array([1000.0 + k, 0.0, 0.0]))
    assert len(h.states) == len(h.commands) == 3
    np.testing.assert_array_equal([x[0] for x in h.states], [3.0, 4.0, 5.0])
    np.testing.assert_array_equal([x[0] for x in h.commands], [1003.0, 1004.0, 1005.0])
    np.testing.assert_array_equal(h.window(3, 3)["states"][:, 0], [3.0, 4.0, 5.0])
    h.start(np.ones(12), CRUISE)  # a new episode forgets the old one
    assert len(h.states) == len(h.commands) == 1


# ============================================================================= 3. TrueModel
def env_run(start: np.ndarray, command: np.ndarray, actions: np.ndarray, inner=None, current=None):
    """Step Remus100-v0 (dt 0.5, depth-heading task) from ``start`` with ``actions`` (H, 3) plus
    ``inner`` at the env's exact states; returns (states (n, 12), applied (n, 3), termination
    step or None)."""
    env = gym.make("Remus100-v0", dt=DT, task="depth_heading", current=current)
    env.reset(options={"state": start, "command": command})
    base = env.unwrapped
    states, applied, ended = [], [], None
    for t, a in enumerate(actions):
        u = a if inner is None else a + inner(base.state[None])[0]
        u = np.clip(u, -1.0, 1.0)
        _, _, terminated, _, info = env.step(u)
        states.append(base.state)
        applied.append(u)
        if terminated:
            ended = t
            assert info["termination"]
            break
    env.close()
    return np.array(states), np.array(applied), ended


@pytest.mark.parametrize("inner", [None, RateDamping()], ids=["open", "damped"])
@pytest.mark.parametrize("current", [None, [0.0, 0.3, 0.0]], ids=["still", "current"])
def test_true_model_is_the_env(inner, current) -> None:
    start = default_state(P, depth=20.0)
    start[[Q, R, W]] = [0.02, -0.03, 0.05]
    command = np.array([1400.0, 0.02, -0.05])
    a = candidates(2, 5, seed=1)
    pred = TrueModel(DT, current=current).predict(started(start, command), a, inner)
    assert isinstance(pred, Prediction) and pred.std_scaled is None
    assert pred.states.shape == (2, 5, 12) and pred.alive.shape == (2, 5) and pred.actions.shape == (2, 5, 3)
    assert pred.alive.all()
    for c in range(2):
        states, applied, ended = env_run(start, command, a[c], inner, current)
        assert ended is None
        np.testing.assert_allclose(pred.states[c], states, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pred.actions[c], applied, rtol=0, atol=1e-12)
    if inner is None:
        np.testing.assert_array_equal(pred.actions, a)
    else:  # the feedback acted
        assert np.abs(pred.actions - a).max() > 1e-3


def test_true_model_applies_the_clipped_inner_loop_at_its_own_states() -> None:
    start = default_state(P, depth=20.0)
    start[[Q, R]] = [0.1, -0.15]
    a = candidates(2, 6, seed=2, spread=0.6)
    a[0, :, 1] = 0.95  # the feedback pushes it past 1: clipped
    inner = RateDamping(k_r=5.0, k_q=5.0)
    pred = TrueModel(DT).predict(started(start), a, inner)
    prior = np.concatenate([np.tile(start, (2, 1, 1)), pred.states[:, :-1]], axis=1)  # s_t before each step
    np.testing.assert_allclose(pred.actions, np.clip(a + inner(prior), -1.0, 1.0), rtol=0, atol=1e-12)
    assert (pred.actions == 1.0).any() and (np.abs(a + inner(prior)) > 1.0).any()
    assert np.all(np.abs(pred.actions) <= 1.0)


def test_true_model_alive_follows_the_envelope_and_stays_false() -> None:
    H = 20
    a = np.zeros((3, H, 3))
    a[..., 0] = 0.5
    a[0, :, 2] = -1.0  # full rise from 1 m: surfaces
    a[1, :, 2] = 1.0  # full dive from 1 m: a pitch abort
    a[2, :, 2] = 0.2  # from a state rising through the surface: surfaces, comes back, then a pitch abort
    starts = [default_state(P, depth=1.0), default_state(P, depth=1.0), default_state(P, depth=0.05)]
    starts[2][W] = -0.2
    model = TrueModel(DT)
    first = []
    for c in range(3):
        pred = model.predict(started(starts[c]), a[c:c + 1])
        states, _, ended = env_run(starts[c], CRUISE, a[c])
        assert ended is not None
        n = ended + 1
        np.testing.assert_allclose(pred.states[0, :n], states, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(pred.alive[0], np.arange(H) < ended)  # False from the leaving step on
        first.append(ended)
    assert first == [7, 5, 0]
    # candidate 2 is back inside the envelope at steps 2.. (z > 0, |theta| < 30 deg) and still not alive
    pred = model.predict(started(starts[2]), a[2:3])
    back = (pred.states[0, :, Z] > 0.0) & (np.abs(pred.states[0, :, THETA]) < 30 * DEG)
    assert back[2:5].all() and not pred.alive[0].any()


def test_true_model_calls_are_independent() -> None:
    model = TrueModel(DT)
    a = candidates(2, 5, seed=3)
    one = model.predict(started(default_state(P, depth=20.0)), a)
    model.predict(started(default_state(P, depth=50.0)), candidates(2, 5, seed=4))  # same batch size: same sim
    again = model.predict(started(default_state(P, depth=20.0)), a)
    np.testing.assert_array_equal(one.states, again.states)


def test_true_model_command_box_is_the_actuator_range() -> None:
    low, high = TrueModel(DT).command_box()
    np.testing.assert_array_equal(low, [0.0, -P.max_fin, -P.max_fin])
    np.testing.assert_array_equal(high, [P.max_rpm, P.max_fin, P.max_fin])
    m = mapping()
    np.testing.assert_array_equal(m.physical_to_action(low), [-1.0, -1.0, -1.0])
    np.testing.assert_array_equal(m.physical_to_action(high), [1.0, 1.0, 1.0])
    mpc = make_mpc(TrueModel(DT), candidates=8, horizon=4, iterations=1, elites=2)
    np.testing.assert_array_equal(mpc.planner.low, -1.0)
    np.testing.assert_array_equal(mpc.planner.high, 1.0)


# ============================================================================= 4. rollout(inner_loop) and SurrogateModel
@pytest.fixture(scope="module")
def records(one_torch_thread):
    pytest.importorskip("torch")
    from remus_env.control_data import collect_control

    recs = collect_control(2, sample_time=DT, record_seconds=60.0, seed=0)
    assert all(len(r) == 120 for r in recs)
    return recs


@pytest.fixture(scope="module")
def true_greybox(records):
    """A grey-box model under the true parameters with the simulator's 0.02 s RK4 step: its
    predictions are the physics' (its GP residual has nothing to learn)."""
    from surrogates.greybox import GreyBox, GreyBoxConfig

    model = GreyBox(GreyBoxConfig(nominal=None, identify=False, integration_step=0.02, **GREYBOX_BUDGET))
    return model.fit(records[:1])


@pytest.fixture(scope="module")
def lagged_gp(records):
    """Independent exact GPs with 2 velocity and 3 command lags (tiny budget): a model whose window matters."""
    from surrogates import registry
    from surrogates.narx import NARXConfig

    model = registry.make("independent_gp", NARXConfig(2, 3), settings={"max_iter_independent": 5, "max_iter": 2})
    return model.fit(records[:1])


def recorded_history(record, k: int) -> History:
    """The History of ``record`` up to its sample k (commands[j] held over [t_j, t_j+1))."""
    h = History()
    h.start(record.states[0], record.commands[0])
    for j in range(1, k + 1):
        h.append(record.states[j], record.commands[j - 1])
    return h


class Recording:
    """An inner loop that records the states it is given."""

    def __init__(self, gain: float = 30.0) -> None:
        self.seen: list[np.ndarray] = []
        self.gain = gain

    def __call__(self, states: np.ndarray) -> np.ndarray:
        self.seen.append(np.array(states))
        out = np.zeros(states.shape[:-1] + (3,))
        out[..., 0] = 2.0 * (states[..., U] - 1.5)
        out[..., 1] = self.gain * states[..., R]
        out[..., 2] = self.gain * states[..., Q] - 0.1
        return out


def test_rollout_actions_are_the_clipped_sequences_plus_the_inner_loop(true_greybox) -> None:
    from surrogates.rollout import prepare_model, rollout

    prepared = prepare_model(true_greybox, "naive")
    start = np.tile(default_state(P, depth=20.0), (3, 1))
    start[:, [Q, R]] = [0.05, -0.08]
    start[2] = default_state(P, depth=0.05)  # candidate 2 rises through the surface: terminated, frozen
    start[2, W] = -0.2
    seqs = candidates(3, 8, seed=5, spread=0.9) * 1.3  # beyond [-1, 1] here and there
    inner = Recording()
    res = rollout(prepared, start, seqs, task="depth_heading", setpoints=[20.0, 0.0], variance=False, inner_loop=inner)
    assert res.terminated.tolist() == [False, False, True] and res.termination[2] == "surfaced"
    assert res.termination_step[2] == 0 and (res.states[2, 2:] == res.states[2, 1]).all()  # frozen after step 0
    assert len(inner.seen) == 8
    for t in range(8):
        np.testing.assert_array_equal(inner.seen[t], res.states[:, t])  # the rollout's own states
        np.testing.assert_allclose(res.actions[:, t], np.clip(seqs[:, t] + inner(res.states[:, t]), -1.0, 1.0),
                                   rtol=0, atol=1e-15)
    assert (np.abs(seqs) > 1.0).any() and (np.abs(res.actions) == 1.0).any()
    np.testing.assert_allclose(res.commands, mapping().action_to_physical(res.actions), rtol=1e-12)
    plain = rollout(prepared, start, seqs, task="depth_heading", setpoints=[20.0, 0.0], variance=False)
    np.testing.assert_array_equal(plain.actions, np.clip(seqs, -1.0, 1.0))
    assert np.abs(plain.states - res.states).max() > 1e-3  # the feedback changed the trajectories


def test_rollout_rejects_bad_sequences(true_greybox) -> None:
    from surrogates.rollout import rollout

    with pytest.raises(ValueError, match=r"action_sequences must have shape \(B, T, 3\), got \(4, 3\)"):
        rollout(true_greybox, default_state(P), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="NaN or inf"):
        rollout(true_greybox, default_state(P), np.full((1, 2, 3), np.nan))


def test_surrogate_model_is_rollout_on_its_history_window(records, lagged_gp) -> None:
    from surrogates.rollout import rollout

    model = SurrogateModel(lagged_gp, variance=True)
    assert model.lags == (2, 2) and model.variance and model.dt == DT and model.name == "independent_gp"
    h = recorded_history(records[1], 40)
    state = h.states[-1]
    a = candidates(3, 6, seed=6)
    window = h.window(2, 2)
    np.testing.assert_array_equal(window["states"], records[1].states[39:41])
    np.testing.assert_array_equal(window["commands"], records[1].commands[38:40])
    pred = model.predict(h, a, RATE_DAMPING)
    res = rollout(model.prepared, state, a, "naive", task="depth_heading", setpoints=[state[Z], state[PSI]],
                  history=window, variance=True, inner_loop=RATE_DAMPING)
    np.testing.assert_allclose(pred.states, res.states[:, 1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pred.actions, res.actions, rtol=0, atol=1e-15)
    assert pred.std_scaled is not None and res.std_scaled is not None
    np.testing.assert_allclose(pred.std_scaled, res.std_scaled, rtol=0, atol=1e-12)
    assert (pred.std_scaled > 0).all()
    np.testing.assert_array_equal(pred.alive, np.arange(6)[None, :] < res.termination_step[:, None])
    # the window matters: a steady history at the current sample predicts otherwise
    steady = rollout(model.prepared, state, a, "naive", task="depth_heading", setpoints=[state[Z], state[PSI]],
                     variance=True, inner_loop=RATE_DAMPING)
    assert np.abs(steady.states[:, 1:] - pred.states).max() > 1e-4
    # means only: no std
    assert SurrogateModel(lagged_gp, variance=False).predict(h, a).std_scaled is None


def test_surrogate_alive_is_false_from_the_terminating_step(true_greybox) -> None:
    model = SurrogateModel(true_greybox)
    a = np.zeros((2, 12, 3))
    a[..., 0] = 0.5
    a[0, :, 2] = -1.0  # full rise from 1 m: surfaces at step 7 (the true model's, above)
    a[1, :, 2] = -0.6  # about trimmed: the buoyancy lifts it out later
    pred = model.predict(started(default_state(P, depth=1.0)), a)
    true = TrueModel(DT).predict(started(default_state(P, depth=1.0)), a)
    np.testing.assert_array_equal(pred.alive, true.alive)
    assert not pred.alive[0, 7:].any() and pred.alive[0, :7].all()
    np.testing.assert_allclose(pred.states[0, :8], true.states[0, :8], rtol=0, atol=1e-6)
    # after its terminating step a surrogate candidate is frozen (the true model keeps integrating)
    np.testing.assert_array_equal(pred.states[0, 8:], np.broadcast_to(pred.states[0, 7], (4, 12)))


@pytest.mark.parametrize("inner", [None, RateDamping()], ids=["open", "damped"])
def test_greybox_under_true_parameters_predicts_as_the_true_model(records, true_greybox, inner) -> None:
    model = SurrogateModel(true_greybox)
    assert model.lags == (1, 0) and not model.variance  # a model without variance: naive means only
    h = recorded_history(records[1], 50)
    a = candidates(4, 12, seed=7)
    pred = model.predict(h, a, inner)
    true = TrueModel(DT).predict(h, a, inner)
    assert pred.std_scaled is None
    np.testing.assert_array_equal(pred.alive, true.alive)
    # to the step that leaves the envelope (after it the surrogate's candidate is frozen, the true one is not)
    upto = np.concatenate([np.ones((4, 1), dtype=bool), true.alive[:, :-1]], axis=1)
    np.testing.assert_allclose(pred.states[upto], true.states[upto], rtol=0, atol=1e-6)
    np.testing.assert_allclose(pred.actions[upto], true.actions[upto], rtol=0, atol=1e-6)
    assert upto.sum() > 30


def test_surrogate_command_box_and_make_mpc_use_the_training_range(true_greybox) -> None:
    model = SurrogateModel(true_greybox)
    low, high = model.command_box()
    scaler = true_greybox.scaler
    np.testing.assert_array_equal(low, scaler.lo[6:])
    np.testing.assert_array_equal(high, scaler.hi[6:])
    assert (low > TrueModel(DT).command_box()[0]).any()  # narrower than the actuators
    mpc = make_mpc(model, candidates=16, horizon=6, iterations=1, elites=4)
    m = mapping()
    np.testing.assert_array_equal(mpc.planner.low, m.physical_to_action(low).astype(float))
    np.testing.assert_array_equal(mpc.planner.high, m.physical_to_action(high).astype(float))
    assert (mpc.planner.low > -1.0).any() and (mpc.planner.high < 1.0).any()
    assert mpc.name == "mpc-greybox" and mpc.dt == DT
    # one control period plans inside the box
    obs = default_state(P, depth=20.0)
    mpc.reset(obs, {"command": CRUISE})
    action = mpc.act(obs, {"command": CRUISE}, np.array([22.0, 10 * DEG, 1.5]))
    assert mpc.plan is not None and mpc.plan.shape == (6, 3)
    assert np.all(mpc.plan >= mpc.planner.low - 1e-12) and np.all(mpc.plan <= mpc.planner.high + 1e-12)
    assert action.dtype == np.float32 and np.all(np.abs(action) <= 1.0)


def test_untrained_surrogate_has_no_command_box(true_greybox) -> None:
    from surrogates.greybox import GreyBox

    model = SurrogateModel(true_greybox)
    model.prepared.model = GreyBox(true_greybox.config)  # the check, on an unfitted model
    with pytest.raises(RuntimeError, match="not trained"):
        model.command_box()


# ============================================================================= 5. RateDamping
def test_rate_damping_values() -> None:
    s = np.zeros((4, 12))
    s[:, R] = [0.0, 0.1, -0.05, 0.02]
    s[:, Q] = [0.03, 0.0, 0.05, -0.2]
    s[:, U] = 1.5  # other states: no effect
    fb = RateDamping(k_r=2.0, k_q=3.0, schedule=None)
    out = fb(s)
    assert out.shape == (4, 3)
    np.testing.assert_array_equal(out[:, 0], 0.0)
    np.testing.assert_allclose(out[:, 1], 2.0 * s[:, R] / P.max_fin, rtol=1e-15)
    np.testing.assert_allclose(out[:, 2], 3.0 * s[:, Q] / P.max_fin, rtol=1e-15)
    assert RateDamping().max_fin == P.max_fin and RateDamping().k_r == RateDamping().k_q == 2.0
    np.testing.assert_allclose(RateDamping(max_fin=0.5, schedule=None)(s)[:, 1], 2.0 * s[:, R] / 0.5, rtol=1e-15)
    assert fb(s[0]).shape == (3,) and fb(np.zeros((2, 5, 12))).shape == (2, 5, 3)
    np.testing.assert_array_equal(RateDamping(k_r=0.0, k_q=0.0)(s), 0.0)
    assert fb.to_dict() == {"type": "RateDamping", "k_r": 2.0, "k_q": 3.0, "max_fin": P.max_fin, "schedule": None}
    # the default schedule: g = (1.5436 / u)^2 clipped, as the autopilot's fin gains
    scheduled = RateDamping(k_r=2.0, k_q=3.0)
    g = (1.5436 / 1.5) ** 2
    np.testing.assert_allclose(scheduled(s)[:, 1], g * 2.0 * s[:, R] / P.max_fin, rtol=1e-4)
    fast = s.copy()
    fast[:, U] = 1.9
    ratio = scheduled(fast)[1, 1] / scheduled(s)[1, 1]
    assert ratio == pytest.approx((1.5 / 1.9) ** 2, rel=1e-12)  # weaker at speed, where the fins bite harder
    assert scheduled.to_dict()["schedule"]["type"] == "ScheduledAutopilot"


def test_rate_damping_damps_the_rates_on_the_true_model() -> None:
    start = default_state(P, depth=30.0)
    start[[Q, R]] = [0.05, 0.1]
    a = np.tile([0.5, 0.0, -0.6], (1, 8, 1))  # roughly trimmed stern plane, rudder 0
    model = TrueModel(DT)
    free = model.predict(started(start), a)
    damped = model.predict(started(start), a, RateDamping())
    r_free, r_damped = np.abs(free.states[0, :, R]), np.abs(damped.states[0, :, R])
    assert r_damped[2:].max() < 0.5 * r_free[2:].min()  # the open-loop yaw rate grows, the damped one decays
    assert r_damped[-1] < 0.1 * start[R] < start[R] < r_free[-1]
    q_free, q_damped = np.abs(free.states[0, :, Q]), np.abs(damped.states[0, :, Q])
    assert q_damped[2:].mean() < q_free[2:].mean()


@pytest.mark.parametrize("name", ["k_r", "k_q", "max_fin"])
@pytest.mark.parametrize("value", [-0.1, math.nan, math.inf, True, "2", None])
def test_rate_damping_rejects_bad_gains(name, value) -> None:
    with pytest.raises(ValueError, match=rf"RateDamping\.{name} must be a finite number >= 0"):
        RateDamping(**{name: value})


def test_rate_damping_max_fin_must_be_positive() -> None:
    with pytest.raises(ValueError, match=r"RateDamping\.max_fin must be > 0, got 0"):
        RateDamping(max_fin=0.0)


# ============================================================================= 6. MPC
class RecordingBackend:
    """A TrueModel that records what each predict call was given and returned."""

    def __init__(self, inner: TrueModel) -> None:
        self.inner = inner
        self.dt, self.name = inner.dt, "rec"
        self.calls: list[dict] = []

    def command_box(self):
        return self.inner.command_box()

    def predict(self, history, actions, inner_loop=None):
        pred = self.inner.predict(history, actions, inner_loop)
        self.calls.append({"n": len(history.states), "state": history.states[-1].copy(),
                           "command": history.commands[-1].copy(), "inner": inner_loop, "pred": pred})
        return pred


class RecordingObjective(TrackingObjective):
    """The default objective that records the actions and previous action it scores."""

    seen: list = []  # a class-level log: the dataclass is frozen

    def returns(self, states, alive, actions, previous, setpoint, std_scaled=None):
        type(self).seen.append((actions, np.array(previous)))
        return super().returns(states, alive, actions, previous, setpoint, std_scaled)


def test_mpc_episode_on_the_true_model() -> None:
    """60 s of quick_schedule (a 5 m dive and a 30 deg turn at t = 0). Measured with seed 0
    (seeds 0..3): final |depth error| 0.07 m (0.07-0.12), |heading error| 0.9 deg (0.1-0.9);
    over the last 10 s at most 0.10 m (0.07-0.20) and 1.8 deg (0.6-1.8)."""
    mpc = make_mpc(TrueModel(DT), candidates=64, horizon=12, iterations=2)
    assert isinstance(mpc, MPC) and isinstance(mpc.planner, CEM) and mpc.inner_loop is RATE_DAMPING
    ep = run_episode(mpc, quick_schedule(), DT)
    assert ep.termination == "" and ep.steps == 120
    e_z = ep.states[:, Z] - ep.setpoints[:, 0]
    e_psi = wrap_angle(ep.states[:, PSI] - ep.setpoints[:, 1])
    assert abs(e_z[-1]) < 0.4, e_z[-1]
    assert abs(e_psi[-1]) < 3 * DEG, np.degrees(e_psi[-1])
    assert np.abs(e_z[-20:]).max() < 0.5 and np.abs(e_psi[-20:]).max() < 4 * DEG
    assert abs(e_z[0]) == pytest.approx(5.0) and abs(e_psi[0]) == pytest.approx(30 * DEG)  # it did move
    assert len(mpc.plan_seconds) == 120 and (np.array(mpc.plan_seconds) > 0).all()
    np.testing.assert_array_equal(ep.plan_seconds, mpc.plan_seconds)
    assert np.all(np.abs(ep.actions) <= 1.0)


@pytest.mark.parametrize("inner", [RATE_DAMPING, None], ids=["damped", "open"])
def test_mpc_control_period(inner) -> None:
    backend = RecordingBackend(TrueModel(DT))
    RecordingObjective.seen = []
    mpc = make_mpc(backend, candidates=16, horizon=6, iterations=2, elites=4, inner_loop=inner,
                   objective=RecordingObjective())
    assert mpc.name == "mpc-rec"
    env = gym.make("Remus100-v0", dt=DT, task="depth_heading")
    start = default_state(P, depth=20.0)
    start[[Q, R]] = [0.04, -0.06]  # the inner loop has something to add
    command = np.array([1200.0, 0.01, -0.03])
    obs, info = env.reset(options={"state": start, "command": command})
    mpc.reset(obs, info)
    m = mapping()
    np.testing.assert_allclose(mpc.planner.mean[0], m.physical_to_action(command), rtol=1e-6)  # warm start at reset
    sp = np.array([22.0, 10 * DEG, 1.5])
    action = mpc.act(obs, info, sp)
    # the first act plans from the reset observation: one state in the history
    assert len(backend.calls) == 2  # one batch per CEM iteration
    assert all(c["n"] == 1 for c in backend.calls)
    for c in backend.calls:
        np.testing.assert_array_equal(c["state"], np.asarray(obs, dtype=np.float64))
        np.testing.assert_array_equal(c["command"], info["command"])
        assert c["inner"] is inner
    # the objective scored the applied actions, the rate term starting from the reset command
    for (acts, previous), c in zip(RecordingObjective.seen, backend.calls):
        assert acts is c["pred"].actions
        np.testing.assert_allclose(previous, m.physical_to_action(command), rtol=1e-6)
    assert action.dtype == np.float32 and action.shape == (3,) and np.all(np.abs(action) <= 1.0)
    plan = mpc.plan
    assert plan is not None and plan.shape == (6, 3)
    want = plan[0] if inner is None else np.clip(plan[0] + inner(np.asarray(obs, dtype=np.float64)[None])[0], -1, 1)
    np.testing.assert_array_equal(action, want.astype(np.float32))
    if inner is not None:
        assert np.abs(action - plan[0]).max() > 1e-3
        # what is applied is the first action the chosen plan was scored with
        again = backend.inner.predict(mpc.history, plan[None], inner)
        np.testing.assert_allclose(action, again.actions[0, 0], rtol=0, atol=1e-6)
    # the next period appends the new sample and the applied command
    obs2, _, _, _, info2 = env.step(action)
    n_before = len(backend.calls)
    mpc.act(obs2, info2, sp)
    new = backend.calls[n_before:]
    assert new and all(c["n"] == 2 for c in new)
    np.testing.assert_array_equal(new[0]["state"], np.asarray(obs2, dtype=np.float64))
    np.testing.assert_array_equal(new[0]["command"], info2["command"])
    np.testing.assert_array_equal(mpc.history.states[0], np.asarray(obs, dtype=np.float64))
    np.testing.assert_allclose(RecordingObjective.seen[-1][1], m.physical_to_action(info2["command"]), rtol=1e-6)
    assert len(mpc.plan_seconds) == 2
    # a reset starts over
    mpc.reset(obs, info)
    assert mpc.plan_seconds == [] and mpc.plan is None and len(mpc.history.states) == 1
    env.close()


def test_make_mpc_planners_and_errors() -> None:
    mpc = make_mpc(TrueModel(DT), planner="mppi", candidates=16, horizon=6, iterations=1, temperature=0.2)
    assert isinstance(mpc.planner, MPPI) and mpc.planner.temperature == 0.2
    np.testing.assert_allclose(mpc.planner.nominal, [0.5, 0.0, 0.0])  # cruise: 1500 of 2000 rpm
    obs = default_state(P, depth=20.0)
    mpc.reset(obs, {"command": CRUISE})
    action = mpc.act(obs, {"command": CRUISE}, np.array([20.0, 0.0, 1.54]))
    assert action.dtype == np.float32 and np.all(np.abs(action) <= 1.0)
    with pytest.raises(ValueError, match=r"unknown planner 'ilqr'; known: \('cem', 'mppi'\)"):
        make_mpc(TrueModel(DT), planner="ilqr")
    with pytest.raises(TypeError):
        make_mpc(TrueModel(DT), planner="cem", not_an_option=1)


# ============================================================================= 7. bad input
def pattern(shape: tuple) -> str:
    """The shape as the message prints it, as a regex."""
    return re.escape(str(tuple(shape)))


@pytest.mark.parametrize("shape", [(5, 3), (2, 5, 2), (1, 2, 5, 3), (3,)])
def test_true_model_rejects_actions_of_the_wrong_shape(shape) -> None:
    with pytest.raises(ValueError, match=r"actions must have shape \(C, H, 3\), got " + pattern(shape)):
        TrueModel(DT).predict(started(default_state(P)), np.zeros(shape))


@pytest.mark.parametrize("shape", [(5, 3), (2, 5, 4)])
def test_surrogate_model_rejects_actions_of_the_wrong_shape(true_greybox, shape) -> None:
    with pytest.raises(ValueError, match=r"actions must have shape \(C, H, 3\), got " + pattern(shape)):
        SurrogateModel(true_greybox).predict(started(default_state(P)), np.zeros(shape))


def test_non_finite_actions_raise() -> None:
    a = np.full((1, 2, 3), 0.5)
    a[0, 1, 2] = np.nan
    with pytest.raises(ValueError):
        TrueModel(DT).predict(started(default_state(P)), a)


def test_mpc_refuses_non_finite_observations_and_setpoints() -> None:
    """A NaN set-point would otherwise score every candidate alike (the terminal cost) and plan garbage."""
    from remus_control.mpc import make_mpc

    mpc = make_mpc(TrueModel(DT), candidates=8, horizon=3, iterations=1)
    start = default_state(P, depth=20.0)
    mpc.reset(start, {"command": [1500.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="setpoint must be 3 finite numbers"):
        mpc.act(start, {"command": [1500.0, 0.0, 0.0]}, np.array([np.nan, 0.0, 1.5]))
    with pytest.raises(ValueError, match="setpoint must be 3 finite numbers"):
        mpc.act(start, {"command": [1500.0, 0.0, 0.0]}, np.array([20.0, 0.0]))
    bad = start.copy()
    bad[8] = np.nan
    with pytest.raises(ValueError, match="obs must be 12 finite numbers"):
        mpc.act(bad, {"command": [1500.0, 0.0, 0.0]}, np.array([20.0, 0.0, 1.5]))
    assert mpc.act(start, {"command": [1500.0, 0.0, 0.0]}, np.array([20.0, 0.0, 1.5])).shape == (3,)


# ============================================================================= 7. robustness
def test_fin_rate_term_costs_degrees_beyond_the_target() -> None:
    obj = only(fin_rate_weight=2.0, fin_rate_target_deg=1.0, fin_range_deg=10.0)
    states, alive = level(1, 2), np.ones((1, 2), dtype=bool)
    actions = np.zeros((1, 2, 3))
    actions[0, 0] = [0.9, 0.05, -0.3]  # from previous 0: rudder 0.5 deg (free), stern 3 deg (2 beyond)
    actions[0, 1] = [0.0, 0.05, -0.3]  # no fin change (the propeller's is not a fin's)
    cost = obj.step_costs(states, alive, actions, np.zeros(3), SP)
    np.testing.assert_allclose(cost, [[2.0 * 2.0, 0.0]])


def test_constraints_use_the_std_at_the_chance_margin() -> None:
    obj = TrackingObjective(pitch_max=25 * DEG, chance_sigmas=2.0, chance_steps=8)
    states = level(3, 4)
    states[..., THETA] = 20 * DEG
    alive = np.ones((3, 4), dtype=bool)
    std = np.zeros((3, 4, 6))
    std[1, :, 4] = 0.2  # q std 0.2 rad/s: sigma_theta = 0.5 sqrt(k 0.04) = 0.1 rad at the first step
    v = obj.violations(states, alive, DT, std)
    assert v["pitch"].tolist() == [False, True, False]
    theta, z = obj.chance_sigmas_of(states, std, DT)
    np.testing.assert_allclose(theta[1], DT * np.sqrt(np.arange(1, 5) * 0.04))
    assert (z[1] > 0).all() and (z[0] == 0).all()
    # the margin applies over chance_steps only: beyond, the limit holds on the mean
    assert not TrackingObjective(chance_steps=0).violations(states, alive, DT, std)["pitch"].any()
    shallow = level(1, 2)
    shallow[..., Z] = 0.4
    assert obj.violations(shallow, np.ones((1, 2), dtype=bool), DT)["depth"].tolist() == [True]
    box = (np.full(6, -0.1), np.full(6, 0.1))  # u = 1.5 m/s is far outside
    assert obj.violations(states, alive, DT, None, box)["data_range"].all()
    dead = alive.copy()
    dead[2, 2:] = False
    assert obj.violations(states, dead, DT)["envelope"].tolist() == [False, False, True]


def test_mpc_refuses_a_variance_penalty_on_a_model_without_variance() -> None:
    with pytest.raises(ValueError, match="variance penalty .* needs a model with a predictive variance"):
        make_mpc(TrueModel(DT), candidates=8, horizon=4, objective=TrackingObjective(uncertainty_weight=0.5))


def test_mpc_falls_back_to_the_pid_with_a_reason_when_every_candidate_violates() -> None:
    from remus_control.autopilot import PIDAutopilot

    strict = TrackingObjective(pitch_max=0.01 * DEG)  # no plan keeps the pitch this close to level
    mpc = make_mpc(TrueModel(DT), candidates=16, horizon=6, iterations=1, objective=strict)
    pid = PIDAutopilot(DT)
    env = gym.make("Remus100-v0", dt=DT, task="depth_heading")
    obs, info = env.reset(options={"state": default_state(P, depth=20.0), "command": CRUISE})
    mpc.reset(obs, info)
    pid.reset(obs, info)
    sp = np.array([25.0, 20 * DEG, 1.5])
    for _ in range(3):
        action = mpc.act(obs, info, sp)
        np.testing.assert_allclose(action, pid.act(obs, info, sp), atol=1e-6)
        obs, *_, info = env.step(action)
    assert [k for k, _ in mpc.fallbacks] == [0, 1, 2]
    assert all("pitch" in reason for _, reason in mpc.fallbacks)
    # unconstrained, the same MPC flies its plan
    free = make_mpc(TrueModel(DT), candidates=16, horizon=6, iterations=1, objective=strict, constrained=False)
    free.reset(obs, info)
    free.act(obs, info, sp)
    assert free.fallbacks == []


def test_time_budget_stops_further_iterations() -> None:
    cem = CEM(4, 16, iterations=5, elites=4)
    cem.deadline = 0.0  # long past: only the first iteration runs
    cem.plan(lambda a: -np.abs(a).sum(axis=(1, 2)))
    assert cem.evaluations == 16
    cem.deadline = None
    cem.plan(lambda a: -np.abs(a).sum(axis=(1, 2)))
    assert cem.evaluations == 5 * 16
    mpc = make_mpc(TrueModel(DT), candidates=8, horizon=4, iterations=4, time_budget=1e-9)
    env = gym.make("Remus100-v0", dt=DT, task="depth_heading")
    obs, info = env.reset(options={"state": default_state(P, depth=20.0), "command": CRUISE})
    mpc.reset(obs, info)
    mpc.act(obs, info, np.array([20.0, 0.0, 1.5]))
    assert mpc.planner.evaluations == 8
    with pytest.raises(ValueError, match="time_budget"):
        make_mpc(TrueModel(DT), time_budget=0.0)


def test_fin_step_limit_bounds_the_planned_fins() -> None:
    """make_mpc(fin_step_deg=d): the planner's fin offsets change by at most d deg per step (the
    propeller free); without the inner loop and the fallback that bounds the applied fins too."""
    d = 0.5
    mpc = make_mpc(TrueModel(DT), candidates=16, horizon=6, iterations=1, fin_step_deg=d, inner_loop=None,
                   fallback=None)
    assert mpc.planner.max_step[0] == np.inf
    ep = run_episode(mpc, quick_schedule(), DT)
    fins = np.degrees(np.asarray(ep.commands)[:, 1:])
    assert np.abs(np.diff(fins, axis=0)).max() <= d + 1e-4
    assert np.abs(fins).max() > 2 * d  # it did move the fins
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match=r"fin_step_deg must be a number of degrees > 0 or None"):
            make_mpc(TrueModel(DT), fin_step_deg=bad)
