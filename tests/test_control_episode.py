"""Set-point schedules, the episode runner, the tracking metrics and the PID baseline (:mod:`remus_control`)."""

from __future__ import annotations

import json
import math
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
import pytest
from helpers import load_script  # noqa: E402

import remus_control.autopilot as autopilot_module
from remus_control.autopilot import PIDAutopilot, feedforward_rpm
from remus_control.controller import Controller
from remus_control.episode import Episode, run_episode
from remus_control.metrics import settle_time, summary, tracking_metrics
from remus_control.schedules import Schedule, quick_schedule, standard_schedules
from remus_env.params import resolve_params
from remus_env.simulator import cruise_speed
from remus_env.state import PSI, THETA, U, X, Y, Z
from remus_env.tasks import DepthHeadingTask

DEG = math.pi / 180.0
CRUISE_ACTION = np.array([0.5, 0.0, 0.0], dtype=np.float32)  # 1500 rpm, fins 0


class ConstantController:
    """A controller that always returns the same action and reports no plan times."""

    name = "constant"

    def __init__(self, action: np.ndarray = CRUISE_ACTION) -> None:
        self.action = np.asarray(action, dtype=np.float32)
        self.plan_seconds: list[float] = []
        self.resets = 0

    def reset(self, obs: np.ndarray, info: Mapping[str, Any]) -> None:
        self.resets += 1

    def act(self, obs: np.ndarray, info: Mapping[str, Any], setpoint: np.ndarray) -> np.ndarray:
        return self.action.copy()


def hold(duration: float = 4.0, current: "tuple[float, float, float] | None" = None) -> Schedule:
    """One set-point from t = 0 (25 m, 30 deg, 1.54 m/s) for ``duration``: short, because under a
    constant cruise action the open-loop unstable vehicle pitches past 30 deg after about 5 s."""
    return Schedule("hold", times=(0.0,), depth=(25.0,), heading=(30 * DEG,), speed=(1.54,), duration=duration,
                    current=current)


def simple(**changes: Any) -> Schedule:
    """A valid two-segment schedule with ``changes``."""
    base: dict[str, Any] = dict(name="simple", times=(0.0, 10.0), depth=(20.0, 25.0), heading=(0.0, 0.5),
                                speed=(1.5, 1.5), duration=20.0)
    return Schedule(**{**base, **changes})


# ----------------------------------------------------------------------------- schedules
@pytest.mark.parametrize("changes, match", [
    ({"name": ""}, "name"),
    ({"times": (1.0, 10.0)}, "times must start at 0"),
    ({"times": (0.0, 0.0)}, "times must be strictly increasing"),
    ({"times": (0.0, math.nan)}, "times must hold finite"),
    ({"times": "0, 10"}, "times must be a sequence"),
    ({"depth": (20.0,)}, "depth must have one value per change time"),
    ({"depth": (20.0, 1.0)}, "depth set-points must be in"),
    ({"depth": (20.0, 99.0)}, "depth set-points must be in"),
    ({"heading": (0.0, math.inf)}, "heading must hold finite"),
    ({"heading": (0.0, 0.1, 0.2)}, "heading must have one value per change time"),
    ({"speed": (1.5, 0.5)}, "speed set-points must be in .*800-2000 rpm"),
    ({"speed": (2.5, 1.5)}, "speed set-points must be in"),
    ({"speed": (1.5, None)}, "speed must hold finite"),
    ({"duration": 10.0}, "duration must be longer than the last change time"),
    ({"duration": math.nan}, "duration must be a finite number"),
    ({"current": (0.0, 0.3)}, "current must be 3 numbers"),
    ({"current": (0.0, math.inf, 0.0)}, "current must hold finite"),
    ({"start_depth": 0.0}, "start_depth must be in"),
    ({"start_heading": math.nan}, "start_heading must be a finite number"),
    ({"start_rpm": 2500.0}, "start_rpm must be in"),
])
def test_schedule_refuses_invalid_fields(changes: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        simple(**changes)


def test_schedule_is_piecewise_constant() -> None:
    s = simple()
    np.testing.assert_array_equal(s(0.0), [20.0, 0.0, 1.5])
    np.testing.assert_array_equal(s(9.999), [20.0, 0.0, 1.5])
    np.testing.assert_array_equal(s(10.0), [25.0, 0.5, 1.5])
    np.testing.assert_array_equal(s(100.0), [25.0, 0.5, 1.5])  # past the end: the last set-point
    np.testing.assert_array_equal(s(-1.0), [20.0, 0.0, 1.5])
    values = s(np.array([0.0, 5.0, 10.0, 15.0]))
    assert values.shape == (4, 3)
    np.testing.assert_array_equal(values[:, 0], [20.0, 20.0, 25.0, 25.0])
    assert s.segments() == [(0.0, 10.0), (10.0, 20.0)]
    assert s.start_command == [1500.0, 0.0, 0.0]


def test_schedule_round_trips_through_json() -> None:
    for s in (simple(current=(0.1, -0.2, 0.0), start_heading=0.3, start_rpm=1400), *standard_schedules().values()):
        d = json.loads(json.dumps(s.to_dict()))
        assert Schedule.from_dict(d) == s
    with pytest.raises(ValueError, match="unknown schedule keys"):
        Schedule.from_dict({**simple().to_dict(), "colour": "red"})
    with pytest.raises(ValueError, match="missing schedule keys"):
        Schedule.from_dict({"name": "x"})


def test_standard_schedules_are_valid_benchmarks() -> None:
    schedules = standard_schedules()
    assert {"depth_heading", "speed_heading", "vertical_current", "gauss_markov_current"} <= set(schedules)
    p = resolve_params(None)
    for name, s in schedules.items():
        assert s.name == name
        assert 300.0 <= s.duration <= 400.0
        gaps = np.diff([*s.times, s.duration])
        assert (gaps >= 90.0).all() and (gaps <= 120.0).all()  # time for a 15 m change, then settled tracking
        depth = np.array([s.start_depth, *s.depth])
        heading = np.array([s.start_heading, *s.heading])
        assert np.abs(np.diff(depth)).max() <= 15.0
        assert all(d == 0.0 or 5.0 <= d <= 15.0 for d in np.abs(np.diff(depth)))
        assert np.degrees(np.abs(np.diff(heading))).max() <= 90.0 + 1e-9
        start = s.start_state()
        assert start.shape == (12,) and np.isfinite(start).all()
        assert start[Z] == s.start_depth and start[PSI] == s.start_heading
        assert start[U] == pytest.approx(cruise_speed(p, s.start_rpm))
    assert schedules["vertical_current"].current == (0.0, 0.2, 0.08)
    assert schedules["gauss_markov_current"].current["model"] == "gauss_markov"
    for name in ("vertical_current", "gauss_markov_current"):
        assert schedules[name].times == schedules["depth_heading"].times
    assert max(schedules["speed_heading"].speed) - min(schedules["speed_heading"].speed) > 0.5
    q = quick_schedule()
    assert q.duration == 60.0 and q.times == (0.0,)
    assert q.depth[0] - q.start_depth == 5.0 and q.heading[0] - q.start_heading == pytest.approx(30 * DEG)


# ----------------------------------------------------------------------------- the episode runner
def test_run_episode_records_every_field() -> None:
    s = hold()
    c = ConstantController()
    ep = run_episode(c, s, dt=0.5)
    n = int(round(s.duration / 0.5))
    assert c.resets == 1 and ep.termination == "" and ep.steps == n
    assert ep.t.shape == (n + 1,) and ep.states.shape == (n + 1, 12) and ep.commands.shape == (n + 1, 3)
    assert ep.actions.shape == (n, 3) and ep.setpoints.shape == (n + 1, 3)
    assert ep.rewards.shape == (n,) and ep.plan_seconds.shape == (n,)
    assert (ep.plan_seconds >= 0).all()  # the controller reports none: run_episode timed act
    np.testing.assert_allclose(ep.t, np.arange(n + 1) * 0.5)
    np.testing.assert_array_equal(ep.commands[0], s.start_command)
    np.testing.assert_array_equal(ep.states[0], s.start_state())
    np.testing.assert_allclose(ep.commands[1:], np.tile([1500.0, 0.0, 0.0], (n, 1)))
    np.testing.assert_array_equal(ep.setpoints, s(ep.t))
    np.testing.assert_array_equal(ep.actions, np.tile(CRUISE_ACTION, (n, 1)))
    expected = DepthHeadingTask().reward(ep.states[1:], ep.actions, ep.setpoints[:-1, :2])[0]
    np.testing.assert_allclose(ep.rewards, expected)
    assert (ep.controller, ep.schedule) == ("constant", "hold")
    d = json.loads(json.dumps(ep.to_dict()))
    back = Episode.from_dict(d)
    np.testing.assert_array_equal(back.states, ep.states)
    assert back.termination == ep.termination


def test_rewards_match_the_envs_own_when_the_set_point_holds() -> None:
    """``hold`` keeps one set-point from t = 0, the one the env is reset with: the env's reward and
    run_episode's recomputed one must agree."""
    s = hold()
    ep = run_episode(ConstantController(), s, dt=0.5)
    env = gym.make("Remus100-v0", dt=0.5, task="depth_heading", max_episode_steps=-1)
    env.reset(options={"state": s.start_state(), "command": s.start_command,
                       "depth_setpoint": s.depth[0], "heading_setpoint": s.heading[0]})
    rewards = np.array([float(env.step(CRUISE_ACTION)[1]) for _ in range(ep.steps)])
    np.testing.assert_allclose(ep.rewards, rewards, rtol=1e-12)


def test_run_episode_stops_on_termination() -> None:
    s = simple(start_depth=3.0, depth=(3.0, 3.0), duration=60.0)
    ep = run_episode(ConstantController(np.array([1.0, 0.0, -1.0], dtype=np.float32)), s, dt=0.5)  # nose up
    assert ep.termination in ("surfaced", "pitch abort")
    assert ep.steps < 120
    assert ep.states.shape == (ep.steps + 1, 12) and ep.rewards.shape == (ep.steps,)
    m = tracking_metrics(ep, s)
    assert m["termination"] == ep.termination
    assert m["segments"][-1]["complete"] is False and m["segments"][-1]["depth_settle_s"] is None


def test_run_episode_refuses_clashing_env_kwargs() -> None:
    with pytest.raises(ValueError, match="env_kwargs must not set"):
        run_episode(ConstantController(), quick_schedule(), env_kwargs={"dt": 0.1})


def test_run_episode_refuses_a_controller_of_another_sample_time() -> None:
    with pytest.raises(ValueError, match="plans at a sample time of 0.5 s"):
        run_episode(PIDAutopilot(0.5), quick_schedule(), dt=0.25)


def test_the_env_gets_the_schedules_current() -> None:
    """A uniform current moves the vehicle with the water (0.3 m/s east: 1.2 m in 4 s) and leaves
    the motion through the water unchanged."""
    a = run_episode(ConstantController(), hold(), dt=0.5)
    b = run_episode(ConstantController(), hold(current=(0.0, 0.3, 0.0)), dt=0.5)
    assert a.termination == b.termination == "" and a.steps == b.steps == 8
    assert b.states[-1, Y] - a.states[-1, Y] == pytest.approx(0.3 * 4.0, abs=1e-6)
    assert b.states[-1, X] == pytest.approx(a.states[-1, X], abs=1e-6)
    np.testing.assert_allclose(b.states[:, U:X], a.states[:, U:X], atol=1e-9)
    np.testing.assert_allclose(b.states[:, Z:], a.states[:, Z:], atol=1e-9)
    # the PID autopilot sees only motion through the water: the same run, carried 0.3 m/s east
    standard = standard_schedules()
    pid_still = run_episode(PIDAutopilot(0.5), simple(duration=30.0), dt=0.5)
    pid_drift = run_episode(PIDAutopilot(0.5), simple(duration=30.0, current=(0.0, 0.3, 0.0)), dt=0.5)
    assert pid_still.termination == pid_drift.termination == ""
    assert pid_drift.states[-1, Y] - pid_still.states[-1, Y] == pytest.approx(9.0, abs=1e-6)
    np.testing.assert_allclose(pid_drift.states[:, Z], pid_still.states[:, Z], atol=1e-9)
    # the named water cases do change the depth run: a down-welling and a wandering vertical angle
    for name in ("vertical_current", "gauss_markov_current"):
        wet = run_episode(PIDAutopilot(0.5), simple(duration=30.0, current=standard[name].current), dt=0.5)
        assert wet.termination == ""
        assert np.abs(wet.states[:, Z] - pid_still.states[:, Z]).max() > 0.05, name


def test_gauss_markov_schedule_is_reproducible_and_seeded() -> None:
    current = standard_schedules()["gauss_markov_current"].current
    runs = [run_episode(PIDAutopilot(0.5), simple(duration=12.0, current=current, current_seed=seed), dt=0.5)
            for seed in (0, 0, 1)]
    np.testing.assert_array_equal(runs[0].states, runs[1].states)
    assert not np.array_equal(runs[0].states[:, Y], runs[2].states[:, Y])
    s = simple(current=current, current_seed=3)
    assert Schedule.from_dict(s.to_dict()) == s
    assert s.mean_current == pytest.approx((0.0, 0.3, 0.0), abs=1e-12)
    with pytest.raises(ValueError, match="current_seed must be an integer"):
        simple(current=current, current_seed=-1)
    with pytest.raises(ValueError, match="mean_speed"):
        simple(current={"model": "gauss_markov"})


def test_random_schedules_cover_the_envelope_and_refuse_bad_input() -> None:
    from remus_control.schedules import ENVELOPE, check_envelope, random_schedule, random_schedules

    schedules = random_schedules(range(40))
    assert len(schedules) == 40 and random_schedule(7) == schedules["random_7"]
    depths = np.array([[s.start_depth, *s.depth] for s in schedules.values()])
    assert depths.min() >= ENVELOPE["depth"][0] and depths.max() <= ENVELOPE["depth"][1]
    assert depths.min() < 8.0 and depths.max() > 60.0  # near-surface and deep work
    turns = np.concatenate([np.degrees(np.abs(np.diff(np.unwrap([s.start_heading, *s.heading]))))
                            for s in schedules.values()])
    assert turns.max() <= 180.0 + 1e-9 and turns.max() > 150.0
    speeds = np.concatenate([s.speed for s in schedules.values()])
    assert speeds.min() >= 1.3 and speeds.max() <= 2.0 and np.ptp(speeds) > 0.4
    both = sum(bool(np.any((np.abs(np.diff([s.start_depth, *s.depth])) > 1.0) & (turns_of(s) > 1.0)))
               for s in schedules.values())
    assert both > 10  # combined dive-and-turn legs
    for s in schedules.values():
        check_envelope(s)
    with pytest.raises(ValueError, match="outside the envelope"):
        check_envelope(simple(depth=(20.0, 97.0)))
    with pytest.raises(ValueError, match="outside the envelope"):
        check_envelope(simple(speed=(1.5, 1.0)))
    with pytest.raises(ValueError, match="seeds must be distinct"):
        random_schedules([1, 1])
    with pytest.raises(ValueError, match="leg_seconds"):
        random_schedule(0, leg_seconds=5.0)


def turns_of(s: Schedule) -> np.ndarray:
    """|heading change| [deg] of each leg of ``s``."""
    return np.degrees(np.abs(np.diff(np.unwrap([s.start_heading, *s.heading]))))


# ----------------------------------------------------------------------------- the PID baseline
def test_pid_autopilot_tracks_the_quick_schedule() -> None:
    s = quick_schedule()
    pid = PIDAutopilot(0.5)
    assert isinstance(pid, Controller)
    ep = run_episode(pid, s, dt=0.5)
    assert ep.termination == ""
    assert len(pid.plan_seconds) == ep.steps
    # measured: |z - 25| = 0.115 m at 60 s, at most 0.131 m after 50 s; heading offset 0.9 deg
    assert abs(ep.states[-1, Z] - 25.0) < 0.3
    assert np.abs(ep.states[ep.t >= 50.0, Z] - 25.0).max() < 0.3
    assert abs(np.degrees(ep.states[-1, PSI]) - 30.0) < 2.0
    assert np.degrees(np.abs(ep.states[:, THETA]).max()) < 30.0  # never near the pitch abort
    m = tracking_metrics(ep, s)
    assert m["depth_settle_s"] is not None and m["heading_settle_s"] is not None


def test_pid_speed_step_settles() -> None:
    """1.54 -> 1.9 m/s at constant depth and heading: measured 2 % band from 6.0 s, 1 % from 7.0 s."""
    s = Schedule("speed_step", times=(0.0,), depth=(20.0,), heading=(0.0,), speed=(1.9,), duration=40.0)
    ep = run_episode(PIDAutopilot(0.5), s, dt=0.5)
    assert ep.termination == ""
    after = ep.t >= 30.0
    assert np.abs(ep.states[after, U] / 1.9 - 1.0).max() < 0.03
    assert ep.commands[1:, 0].max() <= 2000.0 and ep.commands[1:, 0].min() >= 0.0
    assert np.abs(ep.states[:, Z] - 20.0).max() < 0.5
    assert tracking_metrics(ep, s)["segments"][0]["speed_settle_s"] < 15.0


def test_pid_autopilot_checks_its_arguments() -> None:
    with pytest.raises(ValueError, match="dt"):
        PIDAutopilot(0.0)
    with pytest.raises(ValueError, match="k_p_speed"):
        PIDAutopilot(0.5, k_p_speed=-1.0)
    with pytest.raises(ValueError, match="k_i_speed"):
        PIDAutopilot(0.5, k_i_speed=math.nan)
    with pytest.raises(ValueError, match="depth_integral_zone"):
        PIDAutopilot(0.5, depth_integral_zone=0.0)


def test_pid_command_saturates_and_resets() -> None:
    pid = PIDAutopilot(0.5, trim_start=False)
    s = quick_schedule().start_state()
    pid.reset(s, {"command": [1500.0, 0.0, 0.0]})
    assert pid.depth_integral[0] == 0.0 and pid.speed_integral == 0.0
    slow = s.copy()
    slow[U] = 0.5
    command = pid.command(slow, np.array([20.0, 0.0, 2.2]))  # far below the set-point: full rpm
    assert command[0] == 2000.0
    assert pid.speed_integral == 0.0  # saturated towards the error: no integration (anti-windup)
    action = pid.act(s, {}, np.array([20.0, 0.0, 1.54]))
    assert action.dtype == np.float32 and action.shape == (3,) and np.all(np.abs(action) <= 1.0)
    trimmed = PIDAutopilot(0.5)
    trimmed.reset(s, {})
    depth, speed = trimmed.trim()
    assert trimmed.depth_integral[0] == depth > 0.0 and trimmed.speed_integral == speed > 0.0


def test_feedforward_rpm_inverts_cruise_speed() -> None:
    for spec in (None, {"thruster_law": "ariza"}):
        p = resolve_params(spec)
        for rpm in (800.0, 1500.0, 1900.0):
            assert feedforward_rpm(p, cruise_speed(p, rpm)) == pytest.approx(rpm, rel=1e-9)
        assert feedforward_rpm(p, 5.0) == p.max_rpm and feedforward_rpm(p, 0.0) == 0.0
    constant = resolve_params({"thruster_law": "prestero_constant"})  # thrust independent of rpm
    assert feedforward_rpm(constant, 1.0) == 0.0 and feedforward_rpm(constant, 2.0) == constant.max_rpm


def test_feedforward_rpm_solves_a_nonlinear_law(monkeypatch: pytest.MonkeyPatch) -> None:
    """A speed law that is not linear in rpm goes to brentq."""
    monkeypatch.setattr(autopilot_module, "cruise_speed", lambda p, rpm=1500.0: 0.5 + 1e-6 * rpm ** 2 / 2)
    p = resolve_params(None)
    assert feedforward_rpm(p, 0.5 + 1e-6 * 1200.0 ** 2 / 2) == pytest.approx(1200.0, abs=1e-4)
    assert feedforward_rpm(p, 0.1) == 0.0 and feedforward_rpm(p, 10.0) == p.max_rpm


# ----------------------------------------------------------------------------- metrics
def synthetic() -> tuple[Episode, Schedule]:
    """A hand-made episode, dt = 1 s, on a two-segment schedule with known errors.

    Segment 1 (t 0..10, 10 m, 0 rad, 1.5 m/s): depth error 2 m until t = 3, then 0.2 m (settles at
    4 s); heading 1 deg throughout (settled at 0); speed error 0.1 m/s until t = 5, then 0.
    Segment 2 (t 10..20, 12 m, 0.5 rad, 1.5 m/s; its first sample, t = 10, is segment 1's last
    state): depth error -1 m from t = 11 (never settles); heading 10 deg off until t = 14, then 2
    deg off (settles 5 s after the start); speed 0.
    """
    s = Schedule("synthetic", times=(0.0, 10.0), depth=(10.0, 12.0), heading=(0.0, 0.5), speed=(1.5, 1.5),
                 duration=20.0, start_depth=12.0)
    t = np.arange(21.0)
    own = s(t)  # each sample's own segment's set-point: t = 10 s ends segment 1
    own[10] = s.values[0]
    e_z = np.where(t <= 3, 2.0, 0.2)
    e_z[11:] = -1.0
    e_psi = np.full(21, 1.0)
    e_psi[11:] = np.where(t[11:] < 15, 10.0, 2.0)
    e_u = np.where(t <= 5, 0.1, 0.0)
    states = np.zeros((21, 12))
    states[:, Z] = own[:, 0] + e_z
    states[:, PSI] = own[:, 1] + np.radians(e_psi)
    states[:, U] = own[:, 2] + e_u
    states[:, THETA] = np.radians(np.linspace(0.0, -12.0, 21))
    commands = np.zeros((21, 3))
    commands[:, 0] = 1500.0
    commands[1:, 0] = np.arange(20.0) + 1000.0  # mean 1009.5
    commands[1:, 1] = np.radians(3.0)  # delta_r 3 deg from the first step: one change of 3 deg
    commands[1:, 2] = np.radians(4.0) * np.array([1, -1] * 10)  # alternating +/- 4 deg
    ep = Episode(t=t, states=states, commands=commands, actions=np.zeros((20, 3)), setpoints=s(t),
                 rewards=np.full(20, 0.5), plan_seconds=np.arange(1.0, 21.0), termination="", controller="hand",
                 schedule="synthetic")
    return ep, s


def test_settle_time() -> None:
    t = np.arange(5.0)
    assert settle_time(t, np.array([0.0, 0.1, 0.0, 0.0, 0.0]), 0.5) == 0.0
    assert settle_time(t, np.array([1.0, 1.0, 0.1, 0.0, 0.0]), 0.5) == 2.0
    assert settle_time(t, np.array([0.0, 0.0, 0.0, 0.0, 1.0]), 0.5) is None
    assert settle_time(t + 10, np.array([1.0, 0.0, math.nan, 0.0, 0.0]), 0.5) == 3.0  # relative to t[0]
    assert settle_time(t[:0], t[:0], 0.5) is None


def test_tracking_metrics_of_a_known_episode() -> None:
    ep, s = synthetic()
    m = tracking_metrics(ep, s)
    json.dumps(m)
    one, two = m["segments"]
    assert (one["t_start"], one["t_end"], two["t_start"], two["t_end"]) == (0.0, 10.0, 10.0, 20.0)
    assert one["complete"] and two["complete"]
    assert one["depth_settle_s"] == 4.0 and one["heading_settle_s"] == 0.0 and one["speed_settle_s"] == 6.0
    assert two["depth_settle_s"] is None and two["heading_settle_s"] == 5.0 and two["speed_settle_s"] == 0.0
    # second halves: t in [5, 10] and [15, 20], both ends included
    assert one["depth_abs_error_m"] == pytest.approx(0.2)
    assert one["heading_abs_error_deg"] == pytest.approx(1.0)
    assert one["speed_abs_error_mps"] == pytest.approx(0.1 / 6)
    assert two["depth_abs_error_m"] == pytest.approx(1.0)
    assert two["heading_abs_error_deg"] == pytest.approx(2.0)
    assert two["heading_setpoint_deg"] == pytest.approx(np.degrees(0.5))
    # steps: depth 12 (start) -> 10 -> 12; heading 1 deg (start) -> 0 -> 28.6 deg; speed 1.6 (start) -> 1.5 -> 1.5
    assert (one["depth_step"], one["heading_step"], one["speed_step"]) == (True, False, True)
    assert (two["depth_step"], two["heading_step"], two["speed_step"]) == (True, True, False)
    assert m["depth_settle_s"] == 4.0 and m["depth_unsettled"] == 1
    assert m["heading_settle_s"] == 5.0 and m["heading_unsettled"] == 0
    assert m["speed_settle_s"] == 6.0 and m["speed_unsettled"] == 0
    assert m["depth_abs_error_m"] == pytest.approx(0.6)
    assert m["return"] == pytest.approx(10.0) and m["steps"] == 20 and m["termination"] == ""
    # last quarter: t >= 15, 6 samples, depth error -1, heading 2 deg, speed 0
    assert m["last_quarter_depth_abs_error_m"] == pytest.approx(1.0)
    assert m["last_quarter_heading_abs_error_deg"] == pytest.approx(2.0)
    assert m["last_quarter_speed_abs_error_mps"] == pytest.approx(0.0)
    assert m["max_abs_pitch_deg"] == pytest.approx(12.0)
    assert m["fin_effort_deg2"] == pytest.approx(9.0 + 16.0)
    # fin changes over 20 steps x 2 fins: rudder one 3 deg change; stern 4 deg then 19 x 8 deg
    assert m["fin_rate_deg"] == pytest.approx((3.0 + 4.0 + 19 * 8.0) / 40)
    assert m["mean_rpm"] == pytest.approx(1009.5)
    assert m["plan_seconds_median"] == pytest.approx(10.5) and m["plan_seconds_p90"] == pytest.approx(18.1)


def test_tracking_metrics_refuses_bad_bands() -> None:
    ep, s = synthetic()
    with pytest.raises(ValueError, match="depth_band"):
        tracking_metrics(ep, s, depth_band=0.0)


def test_summary_aggregates_schedules() -> None:
    ep, s = synthetic()
    a = tracking_metrics(ep, s)
    b = {**a, "schedule": "other", "return": 20.0, "depth_settle_s": 2.0, "depth_unsettled": 0, "heading_settle_s": None,
         "termination": "pitch abort"}
    c = summary([a, b])
    json.dumps(c)
    assert c["runs"] == 2 and c["terminated_runs"] == 1 and c["schedules"] == ["synthetic", "other"]
    assert c["controller"] == "hand"
    assert c["return"] == pytest.approx(15.0)
    assert c["depth_settle_s"] == pytest.approx(3.0)  # mean of 4 and 2
    assert c["depth_unsettled"] == 1 and c["steps"] == 40  # counts add up
    assert c["heading_settle_s"] == 5.0  # None left out
    assert c["mean_rpm"] == pytest.approx(1009.5)
    assert "segments" not in c
    with pytest.raises(ValueError, match="empty"):
        summary([])


def test_mbrl_loop_example_runs(tmp_path) -> None:
    """examples/mbrl_loop.py end to end on a tiny budget: one grey-box iteration from 60 s of data,
    the PID line, and SAC's policy flown through the schedule (300 env steps, untrained)."""
    import json

    mbrl_loop = load_script("examples/mbrl_loop.py")
    result = mbrl_loop.main(["--out", str(tmp_path), "--kinds", "greybox", "--schedule", "quick", "--initial-seconds", "60",
                             "--iterations", "1",
                             "--candidates", "16", "--horizon", "4", "--plan-iterations", "1", "--sac-steps", "300",
                             "--sac-eval-every", "300"])
    doc = json.loads((tmp_path / "mbrl_loop.json").read_text())
    assert doc["loops"]["greybox"][0]["vehicle_minutes"] == 1.0 and doc["loops"]["greybox"][0]["samples"] == 120
    assert doc["sac"][0]["env_steps"] == 300 and doc["sac"][0]["vehicle_minutes"] == 2.5
    assert set(result["vehicle_minutes_to_pid_error"]) == {"greybox", "sac"}
    assert doc["pid"]["depth_abs_error_m"] < 0.5  # the reference line is a working autopilot
    assert (tmp_path / "mbrl_loop.png").stat().st_size > 0


def test_pid_refuses_a_non_finite_setpoint_before_touching_its_integrals() -> None:
    pid = PIDAutopilot(0.5)
    obs = quick_schedule().start_state()
    pid.reset(obs, {"command": [1500.0, 0.0, 0.0]})
    before = (pid.depth_integral.copy(), pid.speed_integral)
    with pytest.raises(ValueError, match="setpoint must be 3 finite numbers"):
        pid.act(obs, {}, np.array([20.0, np.nan, 1.5]))
    assert pid.depth_integral.tolist() == before[0].tolist() and pid.speed_integral == before[1]


def test_learning_loop_adds_each_episode_and_warm_starts_the_greybox(monkeypatch) -> None:
    """Two iterations on the quick schedule: the second model is fitted on the initial record plus
    the first episode's, and the grey-box's identification starts at the first fit's coefficients."""
    from remus_control import learning
    from surrogates.greybox import perturbed_params

    starts: list = []
    models: list = []
    fit = learning.fit_model

    def spy(kind, data, *, nominal, previous=None, seed=0, settings=None):
        starts.append(previous)
        models.append(fit(kind, data, nominal=nominal, previous=previous, seed=seed, settings=settings))
        return models[-1]

    monkeypatch.setattr(learning, "fit_model", spy)
    curve = learning.learn_to_control(quick_schedule(), kind="greybox", initial_seconds=60.0, iterations=2,
                                      mpc={"candidates": 16, "horizon": 4, "iterations": 1})
    assert [p.samples for p in curve] == [120, 240]  # + the 60 s episode at 0.5 s
    assert [p.vehicle_minutes for p in curve] == [1.0, 2.0]
    assert all(p.metrics["termination"] == "" for p in curve)
    assert starts[0] is None and starts[1] is models[0]  # the second fit starts from the first
    given = resolve_params(perturbed_params(0.3, seed=1))
    assert models[0].params != given  # the first identified the coefficients ...
    assert models[1].config.nominal == models[0].params.to_dict()  # ... and the second started there
    with pytest.raises(ValueError, match="iterations must be an integer >= 1"):
        learning.learn_to_control(quick_schedule(), iterations=0)
    with pytest.raises(ValueError, match="unknown kind"):
        learning.fit_model("gru", [], nominal=None)
