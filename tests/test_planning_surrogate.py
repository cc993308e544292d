"""The planning surrogate: attitude regressors, the grey-box model, the pose the propagator
carries, Monte Carlo poses, the horizon calibration and their persistence.

Tiny real data: six closed-loop control episodes of 60 s at 0.5 s (120 samples each,
:func:`remus_env.control_data.collect_control`), two to train on, the others held out, and one
60 s record of the paper's experiment 4 at 1.5 s for the sample-time checks. The models are
exact GPs with a few L-BFGS-B iterations (seconds). Physics and identities first:

- the attitude columns are sin phi, sin theta of the newest lag's sample;
- the grey-box nominal step under the true parameters *is* the sampled system (to rounding
  with the collector's 0.02 s RK4 step; 4th-order close with coarser steps), and so is its
  free run, pose included; under ±30 % parameters it is clearly wrong, and the GP on its
  residual, or the identification of the coefficients, brings it closer on a held-out record;
- one pose code: ``simulate``, ``Remus100Surrogate-v0``, ``rollout`` and ``predict_ahead``
  give the same poses, each step the documented update (the kinematics integrated along the
  interpolated velocities, plus for the grey-box the defect of that integration on the
  physics' own interval, simulated independently here); integrated from recorded velocities
  the kinematics converge to the recorded pose at second order, which sets the tolerance at
  the 0.5 s sample time;
- Monte Carlo advances one pose per particle, reads each particle's own attitude, reports a
  PSD pose covariance that grows;
- calibration maths against a model whose answer is known (persistence with a constant std),
  then on a trained model; save/load keeps predictions and tables; corrupted tables are
  ``ModelFileError``; bad inputs raise ``ValueError`` naming the problem;
- records without position (NaN x y z psi) free-run, their pose columns reported as NaN.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")

import surrogates  # noqa: E402,F401  (registers Remus100Surrogate-v0)
from remus_env.collect import collect  # noqa: E402
from remus_env.control_data import collect_control  # noqa: E402
from remus_env.dataset import Dataset  # noqa: E402
from remus_env.experiments import paper_experiment  # noqa: E402
from remus_env.params import resolve_params  # noqa: E402
from remus_env.simulator import Remus100Simulator  # noqa: E402
from remus_env.state import PHI, POSE, THETA  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.calibration import HorizonCalibration, coverage, tables_from_dict  # noqa: E402
from surrogates.greybox import HYDRODYNAMIC_COEFFICIENTS, GreyBox, GreyBoxConfig, NominalStep, perturbed_params  # noqa: E402
from surrogates.horizon import calibrate, predict_ahead  # noqa: E402
from surrogates.narx import NARXConfig, Scaler, regressors, training_data  # noqa: E402
from surrogates.persistence import ModelFileError, SavedModel  # noqa: E402
from surrogates.pose import integrate_pose  # noqa: E402
from surrogates.propagation import Propagator  # noqa: E402
from surrogates.rollout import rollout  # noqa: E402
from surrogates.simulate import simulate  # noqa: E402

ENV_ID = "Remus100Surrogate-v0"
DT = 0.5
#: tiny budgets of the residual GP (exact inference: a few hundred samples)
GREYBOX_BUDGET = {"inference": "exact", "max_iter": 5, "max_iter_independent": 8}

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def records():
    """Six 60 s control episodes at 0.5 s (120 samples each): [0:2] train, [3:6] held out."""
    recs = collect_control(6, sample_time=DT, record_seconds=60.0, seed=0)
    assert all(len(r) == 120 and r.meta["sample_time"] == DT for r in recs)
    return recs


@pytest.fixture(scope="module")
def slow_record():
    """The paper's experiment 4 at 1.5 s, 60 s (40 samples)."""
    rec = collect(paper_experiment(4, record_seconds=60.0))
    assert rec.meta["sample_time"] == 1.5
    return rec


@pytest.fixture(scope="module")
def greybox(records):
    """A grey-box model with ±30 % nominal coefficients (kept: ``identify=False``), exact GP residual."""
    model = GreyBox(GreyBoxConfig(nominal=perturbed_params(0.3, 0), identify=False, **GREYBOX_BUDGET))
    return model.fit(records[:2])


@pytest.fixture(scope="module")
def true_greybox(records):
    """A grey-box model under the true parameters (Appendix B, the records' own) with the
    collector's 0.02 s RK4 step: its GP residual has nothing to learn."""
    model = GreyBox(GreyBoxConfig(nominal=None, identify=False, integration_step=0.02, **GREYBOX_BUDGET))
    return model.fit(records[:2])


@pytest.fixture(scope="module")
def gp_attitude(records):
    """Independent exact GPs with the attitude regressors (no physics: the pose is the kinematics')."""
    model = registry.make("independent_gp", NARXConfig(1, 1, attitude="sin", target="delta"),
                          settings={"max_iter_independent": 5, "max_iter": 2})
    return model.fit(records[:2])


@pytest.fixture(scope="module")
def attitude_models(greybox, gp_attitude):
    return {"greybox": greybox, "independent_gp": gp_attitude}


def rmse(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean((a - b) ** 2, axis=0))


def as_actions(params, commands: np.ndarray) -> np.ndarray:
    """Physical commands -> float64 normalised actions (float32 would round the commands)."""
    c = np.asarray(commands, dtype=float)
    return np.stack([2.0 * c[..., 0] / params.max_rpm - 1.0, c[..., 1] / params.max_fin,
                     c[..., 2] / params.max_fin], axis=-1)


def expected_pose(model, pose0: np.ndarray, v0: np.ndarray, v1: np.ndarray, command: np.ndarray) -> np.ndarray:
    """The documented pose update over one interval (physical (N, 6) arrays, commands (N, 3)):
    the kinematics K integrated along the velocities interpolated from v0 to v1; for a model with
    a nominal physics step plus the defect of K on the physics' own interval, simulated here
    independently: eta_nom - K(eta, v0, v_nom)."""
    kin = integrate_pose(pose0.copy(), v0, v1, DT)
    if not registry.kind_of(model).physics:
        return kin
    sim = Remus100Simulator(len(pose0), DT, model.config.integration_step, params=model.params)
    sim.state[:, :6], sim.state[:, 6:] = v0, pose0
    sim.act[:] = command
    sim.step(command)
    return kin + sim.state[:, 6:] - integrate_pose(pose0.copy(), v0, sim.state[:, :6].copy(), DT)


# ----------------------------------------------------------------------------- 1. attitude regressors
@pytest.mark.parametrize("lags", [(1, 1), (2, 3)])
def test_attitude_regressors_are_the_sines_at_the_newest_lag(records, lags) -> None:
    ds = records[0]
    scaler = Scaler.fit(records[:3])
    with_att = NARXConfig(*lags, attitude="sin")
    without = NARXConfig(*lags)
    X, Y = regressors(ds, with_att, scaler)
    X0, Y0 = regressors(ds, without, scaler)
    L = with_att.max_lag
    assert with_att.n_attitude == 2 and without.n_attitude == 0
    assert with_att.n_regressors == without.n_regressors + 2 == X.shape[1]
    np.testing.assert_array_equal(X[:, :-2], X0)
    np.testing.assert_array_equal(Y, Y0)
    # row i predicts sample k = i + L; the attitude is that of sample k - 1 (the newest velocity lag)
    np.testing.assert_array_equal(X[:, -2], np.sin(ds.states[L - 1:-1, PHI]))
    np.testing.assert_array_equal(X[:, -1], np.sin(ds.states[L - 1:-1, THETA]))
    assert not np.allclose(X[:, -2], np.sin(ds.states[L:, PHI]))  # not the predicted sample's

    own = NARXConfig(1, 1, layout="own", attitude="sin").columns()
    assert own.shape == (6, 1 + 3 + 2)
    for d in range(6):
        assert own[d].tolist() == [d, 6, 7, 8, 9, 10]  # own lag, 3 commands, sin phi, sin theta
    np.testing.assert_array_equal(NARXConfig(1, 1, attitude="sin").columns(), np.tile(np.arange(11), (6, 1)))


# ----------------------------------------------------------------------------- 2. grey-box exactness
def test_nominal_step_under_true_parameters_is_the_sampled_system(true_greybox, records) -> None:
    """Commands are held over each sample and the dynamics depend on (v, phi, theta, c) only,
    so the true physics over one interval from the regressor reproduces the next sample."""
    model = true_greybox
    assert model.params == resolve_params(None)  # Appendix B, what the records were collected with
    for ds in records:
        X, Y = regressors(ds, model.narx, model.scaler)
        # the collector's own RK4 step (0.02 s): the same arithmetic up to the scaling round trip
        np.testing.assert_allclose(model.nominal_mean(X), Y, rtol=0, atol=1e-9)
        np.testing.assert_allclose(model.predict_mean(X).numpy(), Y, rtol=0, atol=1e-9)  # the GP adds ~nothing
    # coarser RK4 steps: a 4th-order discretisation error, ~16x smaller per halving
    ds = records[3]
    X, Y = regressors(ds, model.narx, model.scaler)
    err = {h: np.abs(NominalStep(model.params, model.narx, model.scaler, DT, h)(X) - Y).max()
           for h in (0.1, 0.05)}
    assert 8.0 < err[0.1] / err[0.05] < 32.0, err
    assert err[0.05] < 1e-3, err
    # a ±30 % nominal set misses the next sample clearly
    wrong = NominalStep(resolve_params(perturbed_params(0.3, 0)), model.narx, model.scaler, DT, 0.02)
    assert (np.abs(wrong(X) - Y).max(axis=0) > 1e-2).all()


def test_nominal_pose_reuses_the_velocity_step_moved_to_the_pose(true_greybox, records) -> None:
    """The propagator asks for the nominal velocities, then for the pose at the same regressors:
    the second reuses the first step (taken at the origin, heading 0), turned by psi_0 and moved
    to x_0, y_0, z_0. It must be the step taken from the pose itself, to rounding."""
    model = true_greybox
    X, _ = regressors(records[1], model.narx, model.scaler)
    X = X[:64]
    rng = np.random.default_rng(3)
    pose = np.column_stack([rng.uniform(-50, 50, (64, 2)), rng.uniform(5, 60, 64),
                            np.arcsin(X[:, -2]), np.arcsin(X[:, -1]), rng.uniform(-7, 7, 64)])
    fresh = NominalStep(model.params, model.narx, model.scaler, DT)
    v_direct, pose_direct = fresh.with_pose(X, pose)  # nothing cached: the step from the pose
    step = NominalStep(model.params, model.narx, model.scaler, DT)
    v = step(X)
    v_moved, pose_moved = step.with_pose(X, pose)
    np.testing.assert_allclose(v_moved, v, rtol=0, atol=0)
    np.testing.assert_allclose(v_moved, v_direct, rtol=0, atol=1e-12)
    np.testing.assert_allclose(pose_moved, pose_direct, rtol=0, atol=1e-9)
    assert np.abs(pose_moved[:, :2] - pose[:, :2]).max() > 0.1  # it did move
    # another attitude than X's: no reuse, the step from the pose
    other = pose.copy()
    other[:, 4] += 0.1
    np.testing.assert_allclose(step.with_pose(X, other)[1], fresh.with_pose(X, other)[1], rtol=0, atol=0)


def test_free_run_of_the_true_physics_is_the_record(true_greybox, records) -> None:
    """Velocities and pose (the physics' own, not the interpolated kinematics': those miss
    ~0.01-0.04 rad of roll over a record at 0.5 s) to rounding for 10 s; later the open-loop
    unstable vehicle amplifies the rounding (a few mm/s over 60 s on some records)."""
    for ds in records:
        run = simulate(true_greybox, ds)
        err_v = np.abs(run.mean - run.truth).max(axis=1)
        err_pose = np.abs(run.pose - ds.states[:, POSE]).max(axis=1)
        assert err_v[:20].max() < 1e-9 and err_pose[:20].max() < 1e-9, (ds.name, err_v[:20], err_pose[:20])
        assert err_v.max() < 0.05 and err_pose.max() < 0.02, (ds.name, err_v.max(), err_pose.max())


def test_greybox_residual_gp_beats_the_wrong_nominal_on_held_out_data(greybox, records) -> None:
    ds = records[3]
    X, Y = regressors(ds, greybox.narx, greybox.scaler)
    nominal = rmse(greybox.nominal_mean(X), Y)
    mean = greybox.predict_mean(X).numpy()
    np.testing.assert_allclose(greybox.predict(X)["mean"].numpy(), mean, rtol=1e-12, atol=1e-12)
    trained = rmse(mean, Y)
    assert (trained < nominal).all(), (trained, nominal)
    assert trained.mean() < 0.6 * nominal.mean(), (trained, nominal)


def test_greybox_identification_improves_the_nominal_physics(records) -> None:
    """``identify=True`` (the default): least squares on the one-step errors never ends above
    its start (the given set) on the rows it fits, and the corrected coefficients bring the
    nominal step much closer to the true system on a held-out record (summed over outputs)."""
    given = resolve_params(perturbed_params(0.3, 0))
    model = GreyBox(GreyBoxConfig(nominal=perturbed_params(0.3, 0), identify_rows=120, **GREYBOX_BUDGET))
    model.fit(records[:2])
    assert set(HYDRODYNAMIC_COEFFICIENTS) <= set(model.corrections)  # and whatever else it identifies
    assert all(0.2 <= t <= 5.0 for t in model.corrections.values())
    for name, theta in model.corrections.items():
        assert getattr(model.params, name) == pytest.approx(getattr(given, name) * theta, rel=1e-12)
    X, Y, _ = training_data(records[:2], model.narx, model.scaler)
    rows = np.linspace(0, len(X) - 1, 120).astype(int)
    cost = {name: np.sum((NominalStep(p, model.narx, model.scaler, DT)(X[rows]) - Y[rows]) ** 2)
            for name, p in (("given", given), ("identified", model.params))}
    assert cost["identified"] <= cost["given"], cost
    X, Y = regressors(records[4], model.narx, model.scaler)
    before = np.sum((NominalStep(given, model.narx, model.scaler, DT)(X) - Y) ** 2)
    after = np.sum((model.nominal_mean(X) - Y) ** 2)
    assert after < 0.25 * before, (after, before)


# ----------------------------------------------------------------------------- 3. one pose code
@pytest.mark.parametrize("kind", ["greybox", "independent_gp"])
def test_free_run_env_rollout_and_predict_ahead_give_the_same_pose(attitude_models, records, kind) -> None:
    model = attitude_models[kind]
    ds = records[3].subset(0, 60, "head")  # 30 s
    n, L = len(ds), model.narx.max_lag
    run = simulate(model, ds)
    assert run.pose.shape == (n, 6) and np.isfinite(run.pose).all()
    np.testing.assert_array_equal(run.pose[:L], ds.states[:L][:, POSE])
    # every step is the documented pose update from the predicted velocities
    v = run.mean_phys
    for k in range(L, n):
        want = expected_pose(model, run.pose[k - 1:k], v[k - 1:k], v[k:k + 1], ds.commands[k - 1:k])
        np.testing.assert_allclose(run.pose[k], want[0], rtol=0, atol=1e-9)
    # the env driven by the record's commands from the same lag window
    env = gym.make(ENV_ID, model=model, max_episode_steps=-1)
    env.reset(options={"history": {"states": ds.states[:L]}})
    actions = as_actions(env.unwrapped.batch.sim.params, ds.commands)
    env_pose = np.full((n, 6), np.nan)
    env_mean = np.full((n, 6), np.nan)
    for k in range(L, n):
        _, _, terminated, truncated, info = env.step(actions[k - 1])
        assert not (terminated or truncated), info["termination"]
        env_pose[k], env_mean[k] = env.unwrapped.state[POSE], info["mean"]
    np.testing.assert_allclose(env_mean[L:], run.mean_phys[L:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(env_pose[L:], run.pose[L:], rtol=0, atol=1e-9)
    # rollout: a batch of one candidate
    res = rollout(model, ds.states[L - 1], actions[None, L - 1:n - 1], history={"states": ds.states[:L]})
    np.testing.assert_allclose(res.states[0, 1:, 6:], run.pose[L:], rtol=0, atol=1e-9)
    # predict_ahead from one start over the rest of the record: the same steps
    hp = predict_ahead(model, ds, n - L, starts=np.array([L]))
    np.testing.assert_allclose(hp.mean[0], run.mean[L:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(hp.pose[0], run.pose[L:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(hp.cov[0], run.cov[L:], rtol=1e-7, atol=1e-9 * np.abs(run.cov[L:]).max())
    np.testing.assert_array_equal(hp.truth[0], run.truth[L:])
    np.testing.assert_array_equal(hp.pose_truth[0], ds.states[L:][:, POSE])


def test_monte_carlo_free_run_equals_predict_ahead(greybox, records) -> None:
    ds = records[4].subset(0, 60, "head")
    n, L = len(ds), greybox.narx.max_lag
    run = simulate(greybox, ds, "mc", particles=8, seed=3)
    hp = predict_ahead(greybox, ds, n - L, "mc", particles=8, seed=3, starts=np.array([L]))
    np.testing.assert_allclose(hp.mean[0], run.mean[L:], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hp.cov[0], run.cov[L:], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(hp.pose[0], run.pose[L:], rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- 4. pose against truth
def test_pose_from_recorded_velocities_converges_to_the_recorded_pose(records) -> None:
    """The pose integrated from sampled velocities (linear interpolation, RK4) against the
    recorded one, over a whole record. The finer references re-simulate every interval with
    the true physics, sampled m times per interval; their pose error shrinks at second order
    (the interpolation's), so the error at the 0.5 s samples is bounded by 25x that of the
    0.1 s reference (plus a factor 2 for the constant)."""
    ds = records[2]
    S, C = ds.states, ds.commands
    n = len(ds)

    def velocities(m: int) -> list[np.ndarray]:
        """[v at t_k + j dt/m for every interval k] for j = 0..m (true physics, command held)."""
        sim = Remus100Simulator(n - 1, DT / m, 0.02)
        sim.state[:] = S[:-1]
        sim.act[:] = C[:-1]
        out = [S[:-1, :6].copy()]
        for _ in range(m):
            sim.step(C[:-1])
            out.append(sim.state[:, :6].copy())
        if m == 1:  # the re-simulation is the record
            np.testing.assert_allclose(sim.state, S[1:], rtol=0, atol=1e-12)
        return out

    def error(m: int) -> np.ndarray:
        v = velocities(m)
        pose = S[:1, POSE].copy()
        worst = np.zeros(6)
        for k in range(n - 1):
            for j in range(m):
                integrate_pose(pose, v[j][k:k + 1], v[j + 1][k:k + 1], DT / m)
            worst = np.maximum(worst, np.abs(pose[0] - S[k + 1, POSE]))
        return worst

    e = {m: error(m) for m in (1, 5, 25)}
    pos, ang = slice(0, 3), slice(3, 6)
    for part in (pos, ang):
        ratios = e[1][part].max() / e[5][part].max(), e[5][part].max() / e[25][part].max()
        assert all(12.0 < r < 50.0 for r in ratios), (part, ratios, e)  # 5^2 = 25: second order
    assert e[25][pos].max() < 1e-4 and e[25][ang].max() < 2e-4, e[25]  # the kinematics are the simulator's
    tol = 2.0 * 25.0 * e[5]
    assert (e[1] <= tol).all(), (e[1], tol)
    assert e[1][pos].max() < 0.05 and e[1][ang].max() < 0.05, e[1]  # over 60 s at 0.5 s samples


# ----------------------------------------------------------------------------- 5. Monte Carlo poses
class _Spy:
    """Forwards to a model and records the regressors of its ``predict`` calls."""

    def __init__(self, inner) -> None:
        self.inner, self.inputs = inner, []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def predict(self, X, full_cov=True):
        self.inputs.append(np.array(X))
        return self.inner.predict(X, full_cov)


@pytest.mark.parametrize("kind", ["greybox", "independent_gp"])
def test_monte_carlo_integrates_one_pose_per_particle(attitude_models, records, kind) -> None:
    model = attitude_models[kind]
    ds = records[3]
    spy = _Spy(model)
    B, P = 2, 16
    prop = Propagator(spy, B, "mc", P, torch.Generator().manual_seed(0))
    sc = model.scaler
    v, c = sc.scale_outputs(ds.velocities), sc.scale_inputs(ds.commands)
    ks = np.array([10, 60])
    prop.start(v[ks - 1][:, None], np.zeros((B, 0, 3)), pose=ds.states[ks - 1][:, POSE])
    traces = []
    for h in range(12):
        pose0 = prop.particle_pose.copy()
        vel0 = prop.particle_windows[:, :, :6].copy()
        step = prop.step(c[ks - 1 + h])
        assert not step.diverged.any()
        # each particle's own attitude in its own regressor
        x = spy.inputs[-1].reshape(B, P, -1)
        np.testing.assert_array_equal(x[..., -2], np.sin(pose0[..., 3]))
        np.testing.assert_array_equal(x[..., -1], np.sin(pose0[..., 4]))
        # each particle's pose advanced from its own velocities (and its own physics step)
        vel1 = prop.particle_windows[:, :, :6]
        want = expected_pose(model, pose0.reshape(-1, 6), sc.unscale_outputs(vel0).reshape(-1, 6),
                             sc.unscale_outputs(vel1).reshape(-1, 6), np.repeat(ds.commands[ks - 1 + h], P, axis=0))
        np.testing.assert_allclose(prop.particle_pose, want.reshape(B, P, 6), rtol=0, atol=1e-9)
        assert (prop.particle_pose[..., 0].std(axis=1) > 0).all()  # the particles' poses differ
        np.testing.assert_allclose(step.pose, prop.particle_pose.mean(axis=1), rtol=0, atol=1e-12)
        for b in range(B):
            np.testing.assert_allclose(step.pose_cov[b], np.cov(prop.particle_pose[b].T), rtol=1e-10, atol=1e-18)
            eig = np.linalg.eigvalsh(step.pose_cov[b])
            assert eig.min() >= -1e-12 * max(eig.max(), 1e-300), eig
        traces.append(np.trace(step.pose_cov, axis1=1, axis2=2))
    traces = np.array(traces)  # (steps, B)
    assert (traces[0] > 0).all()
    assert (traces[-1] > 10.0 * traces[0]).all() and (traces[-1] > traces[len(traces) // 2]).all(), traces
    naive = Propagator(model, 1, "naive")
    naive.start(v[:1][:, None], np.zeros((1, 0, 3)), pose=ds.states[:1, POSE])
    assert naive.step(c[:1]).pose_cov is None


# ----------------------------------------------------------------------------- 6. calibration maths
def test_calibration_factors_and_checks() -> None:
    table = np.arange(1.0, 19.0).reshape(3, 6)
    cal = HorizonCalibration("naive", table)
    age = np.array([0, 1, 2, 3, 4, 12])
    f = cal.factors(age)
    np.testing.assert_array_equal(f[:4], table[[0, 0, 1, 2]])  # age 0 is treated as 1
    np.testing.assert_allclose(f[4], table[-1] * np.sqrt(4 / 3), rtol=1e-15)
    np.testing.assert_allclose(f[5], table[-1] * 2.0, rtol=1e-15)
    back = HorizonCalibration.from_dict(json.loads(json.dumps(cal.to_dict())))
    np.testing.assert_array_equal(back.table, table)
    assert back.propagation == "naive"
    good = cal.to_dict()
    bad_tables = {"NaN": [[float("nan")] * 6], "zero": [[0.0] * 6], "negative": [[-1.0] * 6],
                  "inf": [[float("inf")] * 6], "5 outputs": [[1.0] * 5], "flat": [1.0] * 6, "empty": [],
                  "text": [["a"] * 6]}
    for why, t in bad_tables.items():
        with pytest.raises(ValueError, match="calibration"):
            HorizonCalibration.from_dict({**good, "table": t})
        assert why
    for prop in ("exact", None, 3):
        with pytest.raises(ValueError, match="propagation"):
            HorizonCalibration.from_dict({**good, "propagation": prop})
    with pytest.raises(ValueError, match="holds a table for"):
        tables_from_dict({"mc": good}, "model m")
    with pytest.raises(ValueError, match="must be an object"):
        HorizonCalibration.from_dict([1, 2])


class _Persistence(SavedModel):
    """A model whose calibration is known in closed form: the NARX persistence model (delta
    target, zero mean increment: every prediction is the start velocity) with a constant
    predictive standard deviation ``sigma`` (6,). Steps as a registered Gaussian kind."""

    kind = "independent_gp"
    trained = True
    train_seconds = 0.0

    def __init__(self, records, sigma) -> None:
        self.narx = NARXConfig(1, 1, target="delta")
        self.scaler = Scaler.fit(records)
        self.sample_time = DT
        self.sigma = np.asarray(sigma, dtype=float)
        self.calibration: dict = {}
        self.noise_variance = np.zeros(6)

    def predict(self, X, full_cov=True):
        B = len(X)
        cov = torch.from_numpy(np.tile(np.diag(self.sigma ** 2), (B, 1, 1)))
        return {"mean": torch.zeros(B, 6, dtype=torch.float64), "cov_f": cov, "cov_y": cov}

    def predict_mean(self, X):
        return torch.zeros(len(X), 6, dtype=torch.float64)


def test_calibrate_reproduces_the_known_answer(records) -> None:
    held = records[3:]
    sigma = np.array([0.01, 0.02, 0.05, 0.1, 0.2, 0.5])
    model = _Persistence(records[:3], sigma)
    H = 6
    cal = calibrate(model, held, H, regimes=None)  # the pooled table
    # the answer: every run k1 predicts v_{k1-1} for all its steps, with std sigma
    z, err_all = [], []
    for ds in held:
        v = model.scaler.scale_outputs(ds.velocities)
        ks = np.arange(1, len(ds) - H + 1)
        err = np.abs(np.stack([v[ks + h] - v[ks - 1] for h in range(H)], axis=1))  # (B, H, 6)
        z.append(err / (sigma + 1e-12))
        err_all.append(err)
    z, err = np.concatenate(z), np.concatenate(err_all)
    want = np.maximum.accumulate(np.maximum(np.quantile(z, 0.95, axis=0) / 2.0, 1e-6), axis=0)
    np.testing.assert_allclose(cal.table, want, rtol=1e-12)
    assert cal.runs == len(z) and cal.records == tuple(d.name for d in held) and cal.propagation == "naive"
    np.testing.assert_allclose(cal.coverage_raw, (err <= 2.0 * sigma).reshape(-1, 6).mean(axis=0), rtol=0, atol=1e-15)
    # calibrated: cov = sigma^2 s_h^2 for h <= H, then s_H^2 h / H
    model.set_calibration(cal)
    hp = predict_ahead(model, held[0], 2 * H)
    assert hp.calibrated
    var = np.diagonal(hp.cov, axis1=2, axis2=3)
    s = np.concatenate([cal.table, cal.table[-1] * np.sqrt(np.arange(H + 1, 2 * H + 1) / H)[:, None]])
    np.testing.assert_allclose(var, np.broadcast_to(sigma ** 2 * s ** 2, var.shape), rtol=1e-12)
    raw = predict_ahead(model, held[0], 2 * H, calibrated=False)
    assert not raw.calibrated
    np.testing.assert_allclose(np.diagonal(raw.cov, axis1=2, axis2=3), np.broadcast_to(sigma ** 2, var.shape))
    np.testing.assert_array_equal(raw.mean, hp.mean)


def test_calibrated_coverage_on_the_calibration_records(greybox, records, monkeypatch) -> None:
    """A split-conformal quantile fitted on the held-out records covers 95 % of them at every
    step and output (to the quantile's interpolation: at least (floor(0.95 (N - 1)) + 1) / N);
    the raw coverage is the one the calibration reports."""
    held = records[3:]
    H = 8
    cal = calibrate(greybox, held, H, regimes=None, spread=None)  # the pooled table (tests/test_closed_loop.py)
    monkeypatch.setitem(greybox.calibration, "naive", cal)
    raw = [predict_ahead(greybox, d, H, calibrated=False) for d in held]
    hps = [predict_ahead(greybox, d, H) for d in held]
    assert all(hp.calibrated for hp in hps) and not any(hp.calibrated for hp in raw)
    err = np.concatenate([hp.truth - hp.mean for hp in hps])
    std = np.sqrt(np.concatenate([hp.var for hp in hps]))
    err_raw = np.concatenate([hp.truth - hp.mean for hp in raw])
    std_raw = np.sqrt(np.concatenate([hp.var for hp in raw]))
    np.testing.assert_array_equal(err, err_raw)  # calibration scales what is reported, never the means
    np.testing.assert_allclose(std, std_raw * cal.table[None], rtol=1e-12)
    np.testing.assert_allclose(coverage(err_raw, std_raw), cal.coverage_raw, rtol=0, atol=1e-12)
    N = len(err)
    assert N == cal.runs
    floor = (np.floor(0.95 * (N - 1)) + 1) / N
    per_step = np.stack([coverage(err[:, h], std[:, h]) for h in range(H)])  # (H, 6)
    assert (per_step >= floor - 1e-12).all(), per_step
    z = np.abs(err_raw) / (std_raw + 1e-12)
    raw_rows = np.isclose(cal.table, np.quantile(z, 0.95, axis=0) / 2.0, rtol=1e-12)  # not raised by monotonicity
    assert raw_rows[0].all()
    assert (per_step[raw_rows] <= floor + 1.0 / N + 1e-12).all(), per_step
    pooled = coverage(err, std)
    # the non-decreasing table over-covers later steps where the raw quantile dips
    assert ((pooled >= 0.93) & (pooled <= 0.99)).all(), pooled
    assert (np.asarray(cal.coverage_raw) < 0.9).any()  # the raw std was over-confident somewhere


# ----------------------------------------------------------------------------- 7. persistence
def test_greybox_with_calibration_roundtrips(greybox, records, tmp_path, monkeypatch) -> None:
    cal = calibrate(greybox, records[3:5], 4)
    monkeypatch.setitem(greybox.calibration, "naive", cal)
    greybox.save(tmp_path / "gb")
    loaded = registry.load(tmp_path / "gb")
    assert isinstance(loaded, GreyBox) and loaded.kind == "greybox"
    assert loaded.params == greybox.params and loaded.sample_time == DT
    np.testing.assert_array_equal(loaded.calibration["naive"].table, cal.table)
    assert loaded.calibration["naive"].coverage_raw == cal.coverage_raw
    assert loaded.calibration["naive"].records == cal.records
    X, _ = regressors(records[5], greybox.narx, greybox.scaler)
    a, b = greybox.predict(X), loaded.predict(X)
    for key in ("mean", "cov_y", "cov_f"):
        np.testing.assert_allclose(b[key].numpy(), a[key].numpy(), rtol=1e-12, atol=1e-15)
    pa, pb = predict_ahead(greybox, records[5], 4), predict_ahead(loaded, records[5], 4)
    assert pa.calibrated and pb.calibrated
    np.testing.assert_allclose(pb.mean, pa.mean, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pb.cov, pa.cov, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(pb.pose, pa.pose, rtol=1e-12, atol=1e-12)

    meta = json.loads((tmp_path / "gb" / "model.json").read_text())
    table = meta["calibration"]["naive"]["table"]

    def corrupted(name: str, change) -> str:
        m = json.loads(json.dumps(meta))
        change(m)
        target = tmp_path / name
        target.mkdir()
        (target / "tensors.pt").write_bytes((tmp_path / "gb" / "tensors.pt").read_bytes())
        (target / "model.json").write_text(json.dumps(m))  # NaN is written as the token NaN
        return str(target)

    def set_row(value):
        return lambda m: m["calibration"]["naive"].__setitem__("table", [[value] * 6] + table[1:])

    with pytest.raises(ModelFileError):
        registry.load(corrupted("nan", set_row(float("nan"))))
    for name, change in {"zero": set_row(0.0), "negative": set_row(-2.0),
                         "shape": lambda m: m["calibration"]["naive"].__setitem__("table", [r[:5] for r in table]),
                         "propagation": lambda m: m["calibration"]["naive"].__setitem__("propagation", "exact"),
                         "key": lambda m: m["calibration"].__setitem__("mc", m["calibration"].pop("naive"))}.items():
        with pytest.raises(ModelFileError, match="calibration"):
            registry.load(corrupted(name, change))


# ----------------------------------------------------------------------------- 8. bad input
def test_bad_configurations_and_records(records, slow_record, greybox) -> None:
    with pytest.raises(ValueError, match="attitude"):
        NARXConfig(attitude="cos")
    with pytest.raises(ValueError, match="attitude"):
        GreyBoxConfig(narx=NARXConfig(1, 1))
    fast = records[0]
    for model in (GreyBox(GreyBoxConfig(**GREYBOX_BUDGET)),
                  registry.make("independent_gp", NARXConfig(1, 1, attitude="sin"), settings={"max_iter": 1})):
        with pytest.raises(ValueError) as e:
            model.fit([fast, slow_record])
        message = str(e.value)
        assert all(s in message for s in (fast.name, slow_record.name, "0.5 s", "1.5 s")), message
    # a record without attitude
    states = fast.states.copy()
    states[:, [PHI, THETA]] = np.nan
    no_attitude = Dataset(fast.t.copy(), fast.commands.copy(), states, {"name": "no_attitude", "sample_time": DT})
    for model in (GreyBox(GreyBoxConfig(**GREYBOX_BUDGET)),
                  registry.make("independent_gp", NARXConfig(1, 1, attitude="sin"), settings={"max_iter": 1})):
        with pytest.raises(ValueError, match="attitude"):
            model.fit([no_attitude])
    with pytest.raises(ValueError, match="attitude"):
        simulate(greybox, no_attitude)
    with pytest.raises(ValueError, match="attitude"):
        predict_ahead(greybox, no_attitude, 3)
    training_data([no_attitude], NARXConfig(1, 1))  # accepted without attitude
    # NaN position and heading: accepted by the regressors with attitude
    states = fast.states.copy()
    states[:, [6, 7, 8, 11]] = np.nan
    no_position = Dataset(fast.t.copy(), fast.commands.copy(), states, {"name": "no_position", "sample_time": DT})
    X, _ = regressors(no_position, NARXConfig(1, 1, attitude="sin"), greybox.scaler)
    assert np.isfinite(X).all()
    # the model's sample time against an env's and a record's
    with pytest.raises(ValueError, match="1.5 s"):
        gym.make(ENV_ID, model=greybox, dt=1.5)
    with pytest.raises(ValueError, match="1.5 s"):
        simulate(greybox, slow_record)
    with pytest.raises(ValueError, match="1.5 s"):
        predict_ahead(greybox, slow_record, 3)


@pytest.mark.parametrize("attitude", ["none", "sin"])
def test_free_run_on_a_record_without_position(records, attitude) -> None:
    """Records of body velocities (and attitude) without position, e.g. from a DVL: the
    velocity recursion does not need the position (``check_dataset`` accepts the NaN), so
    ``simulate`` and ``predict_ahead`` should run on them (the pose then unknown)."""
    blank = []
    for ds in records[:2]:
        states = ds.states.copy()
        states[:, POSE if attitude == "none" else [6, 7, 8, 11]] = np.nan
        blank.append(Dataset(ds.t.copy(), ds.commands.copy(), states, {"name": f"{ds.name}_vel", "sample_time": DT}))
    model = registry.make("independent_gp", NARXConfig(1, 1, attitude=attitude),
                          settings={"max_iter": 1, "max_iter_independent": 3})
    model.fit(blank[:1])  # training accepts them
    run = simulate(model, blank[1])
    assert np.isfinite(run.mean).all()
    hp = predict_ahead(model, blank[1], 4)
    assert np.isfinite(hp.mean).all()
    unknown = [0, 1, 2, 5] if attitude == "sin" else list(range(6))
    assert np.isnan(run.pose[run.start:, unknown]).all() and np.isnan(hp.pose[..., unknown]).all()
    if attitude == "sin":  # roll and pitch are integrated from the predicted velocities
        assert np.isfinite(hp.pose[..., [3, 4]]).all()
