"""Body velocities from logged signals (remus_io.velocity), against a simulated REMUS record: what a
DVL mounted with a rotation and a lever arm, an upside-down IMU and a navigation solution would
measure, turned back into u..r."""

from __future__ import annotations

import math

import numpy as np
import pytest

from remus_env.dataset import Dataset
from remus_env.dynamics import kinematics
from remus_env.manoeuvres import Manoeuvre, run_manoeuvres
from remus_env.signals import Constant
from remus_io.velocity import (
    FLU_TO_FRD,
    attitude_from_ros,
    body_rates_from_attitude,
    body_velocities,
    frd_from_flu,
    ned_from_enu,
    rotation_body_to_ned,
)


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


#: a DVL turned 45 degrees about z (a Janus array) and pitched 5 degrees, 0.4 m aft, below the axis
R_DVL = rot_z(math.radians(45)) @ rot_y(math.radians(5))
OFFSET = np.array([-0.4, 0.03, 0.12])
#: an IMU mounted upside down and 3 degrees off in yaw
R_IMU = rot_x(math.pi) @ rot_z(math.radians(3))
CURRENT = np.array([0.2, -0.1, 0.02])


@pytest.fixture(scope="module")
def record() -> Dataset:
    """600 samples (0.1 s) of a turning dive: rates up to 0.2 rad/s, heading past -pi, heave."""
    m = Manoeuvre("dive_turn", "dive and turn", 60.0, Constant(1500.0), Constant(40.0), rudder="turn",
                  rudder_deg=13.6, turn_start=5.0)
    return run_manoeuvres([m], sample_time=0.1)[0]


def measured(ds: Dataset, current: np.ndarray) -> dict[str, np.ndarray]:
    """What the sensors would log (over the ground where a sensor sees the ground)."""
    nu, att = ds.velocities, ds.states[:, 9:12]
    v, omega = nu[:, :3], nu[:, 3:]
    R = rotation_body_to_ned(att)
    ground = v + np.einsum("nji,j->ni", R, current)  # body-axes velocity over the ground
    at_dvl = ground + np.cross(omega, OFFSET)  # the DVL's point moves with v + omega x r
    ned = np.einsum("nij,nj->ni", R, v) + current
    return {"dvl": at_dvl @ R_DVL,  # R_DVL^T per row
            "imu": omega @ R_IMU, "ned": ned, "zdot": ned[:, 2], "att": att}


def test_the_rotation_is_the_models_kinematics() -> None:
    rng = np.random.default_rng(1)
    att = np.column_stack([rng.uniform(-3, 3, 20), rng.uniform(-1.4, 1.4, 20), rng.uniform(-7, 7, 20)])
    R = rotation_body_to_ned(att)
    for k in range(20):
        s = [math.sin(a) for a in att[k]]
        c = [math.cos(a) for a in att[k]]
        for j, e in enumerate(np.eye(3)):
            xd = kinematics(*e, 0.0, 0.0, 0.0, s[0], c[0], s[1], c[1], s[2], c[2])[:3]
            np.testing.assert_allclose(R[k][:, j], xd, atol=1e-15)
        np.testing.assert_allclose(R[k] @ R[k].T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(rotation_body_to_ned([0, 0, math.pi / 2])[0] @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_dvl_with_lever_arm_and_imu_recover_the_body_velocities(record: Dataset) -> None:
    m = measured(record, np.zeros(3))
    nu = body_velocities(dvl_velocity=m["dvl"], dvl_rotation=R_DVL, dvl_offset=OFFSET, imu_rates=m["imu"],
                         imu_rotation=R_IMU)
    np.testing.assert_allclose(nu, record.velocities, rtol=0, atol=1e-12)
    # without the lever-arm correction the sway and heave would be off by omega x r (centimetres per second)
    off = body_velocities(dvl_velocity=m["dvl"], dvl_rotation=R_DVL, imu_rates=m["imu"], imu_rotation=R_IMU)
    assert np.abs(off[:, :3] - record.velocities[:, :3]).max() > 0.02


def test_a_current_is_removed_from_bottom_track_and_navigation(record: Dataset) -> None:
    m = measured(record, CURRENT)
    nu = body_velocities(dvl_velocity=m["dvl"], dvl_rotation=R_DVL, dvl_offset=OFFSET, imu_rates=m["imu"],
                         imu_rotation=R_IMU, attitude=m["att"], current=CURRENT)
    np.testing.assert_allclose(nu, record.velocities, rtol=0, atol=1e-12)
    nav = body_velocities(ned_velocity=m["ned"], attitude=m["att"], current=CURRENT, imu_rates=m["imu"],
                          imu_rotation=R_IMU)
    np.testing.assert_allclose(nav, record.velocities, rtol=0, atol=1e-12)
    # a water-track DVL is already through the water: the current is not removed again
    water = measured(record, np.zeros(3))["dvl"]
    nu = body_velocities(dvl_velocity=water, dvl_rotation=R_DVL, dvl_offset=OFFSET, dvl_track="water",
                         imu_rates=m["imu"], imu_rotation=R_IMU, attitude=m["att"], current=CURRENT)
    np.testing.assert_allclose(nu, record.velocities, rtol=0, atol=1e-12)


def test_dvl_dropouts_are_filled_from_navigation_and_heave_from_depth(record: Dataset) -> None:
    m = measured(record, np.zeros(3))
    dvl = m["dvl"].copy()
    dvl[100:150] = np.nan  # lost bottom lock
    nu = body_velocities(dvl_velocity=dvl, dvl_rotation=R_DVL, dvl_offset=OFFSET, imu_rates=m["imu"],
                         imu_rotation=R_IMU, attitude=m["att"], ned_velocity=m["ned"])
    np.testing.assert_allclose(nu, record.velocities, rtol=0, atol=1e-12)
    alone = body_velocities(dvl_velocity=dvl, dvl_rotation=R_DVL, dvl_offset=OFFSET, imu_rates=m["imu"],
                            imu_rotation=R_IMU)
    assert np.isnan(alone[100:150, :3]).all() and not np.isnan(alone[:100]).any()
    # a DVL with no vertical solution (axes aligned with the body, w NaN): u, v corrected, w from the depth rate
    v_dvl = record.velocities[:, :3] + np.cross(record.velocities[:, 3:], OFFSET)
    v_dvl[:, 2] = np.nan
    nu = body_velocities(dvl_velocity=v_dvl, dvl_offset=OFFSET, imu_rates=record.velocities[:, 3:],
                         attitude=m["att"], depth_rate=m["zdot"])
    np.testing.assert_allclose(nu, record.velocities, rtol=0, atol=1e-12)
    # a rotated DVL needs its third component for all three: no depth rate can stand in for it
    rotated = m["dvl"] * [1, 1, np.nan]
    nu = body_velocities(dvl_velocity=rotated, dvl_rotation=R_DVL, imu_rates=m["imu"], imu_rotation=R_IMU)
    assert np.isnan(nu[:, :3]).all() and not np.isnan(nu[:, 3:]).any()
    # the depth differentiated numerically: as good as the 0.1 s sampling
    nu = body_velocities(dvl_velocity=record.velocities[:, :3] * [1, 1, np.nan], imu_rates=record.velocities[:, 3:],
                         attitude=m["att"], depth=record.states[:, 8], t=record.t)
    assert np.abs(nu[:, 2] - record.velocities[:, 2]).max() < 3e-3
    assert np.abs(record.velocities[:, 2]).max() > 0.1


def test_rates_from_the_attitude_when_there_is_no_gyro(record: Dataset) -> None:
    att = record.states[:, 9:12].copy()
    assert att[:, 2].min() < -math.pi
    att[:, 2] = np.angle(np.exp(1j * att[:, 2]))  # a logged heading wraps: unwrapped inside
    rates = body_rates_from_attitude(att, record.t)
    err = np.abs(rates - record.velocities[:, 3:])
    assert err.max() < 1e-2 and np.sqrt((err ** 2).mean()) < 2e-3  # peaks of 0.2 rad/s
    nav = body_velocities(ned_velocity=measured(record, np.zeros(3))["ned"], attitude=att, t=record.t)
    np.testing.assert_allclose(nav[:, :3], record.velocities[:, :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(nav[:, 3:], rates, rtol=0, atol=0)


def test_a_ros_flu_sensor_is_a_mount_rotation(record: Dataset) -> None:
    flu = record.velocities[:, 3:] * [1, -1, -1]  # a REP 103 gyro: y left, z up
    nu = body_velocities(ned_velocity=measured(record, np.zeros(3))["ned"], attitude=record.states[:, 9:12],
                         imu_rates=flu, imu_rotation=FLU_TO_FRD)
    np.testing.assert_allclose(nu, record.velocities, rtol=0, atol=1e-12)


def test_a_ros_log_in_enu_and_flu_converts_to_ned_and_frd(record: Dataset) -> None:
    """What a REP 103 vehicle logs: the same motion seen in ENU / FLU axes."""
    T = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # ENU <-> NED (its own inverse)
    att = record.states[:, 9:12]
    R_ned = rotation_body_to_ned(att)
    R_enu = np.einsum("ij,njk,kl->nil", T, R_ned, FLU_TO_FRD)  # R_enu_flu = T R_ned_frd D
    # the ROS orientation's zyx angles are those of R_enu; recover them from the matrix
    yaw = np.unwrap(np.arctan2(R_enu[:, 1, 0], R_enu[:, 0, 0]))
    pitch = -np.arcsin(R_enu[:, 2, 0])
    roll = np.arctan2(R_enu[:, 2, 1], R_enu[:, 2, 2])
    back = attitude_from_ros(roll, pitch, yaw)
    np.testing.assert_allclose(back[:, :2], att[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (back[:, 2] - att[:, 2]))), 0.0, atol=1e-12)
    v_ned = np.einsum("nij,nj->ni", R_ned, record.velocities[:, :3])
    v_enu = v_ned @ T.T
    np.testing.assert_allclose(ned_from_enu(v_enu), v_ned, atol=1e-15)
    gyro_flu = record.velocities[:, 3:] * [1, -1, -1]
    nu = body_velocities(ned_velocity=ned_from_enu(v_enu), attitude=back, imu_rates=frd_from_flu(gyro_flu))
    np.testing.assert_allclose(nu, record.velocities, rtol=0, atol=1e-12)


def test_bad_inputs_are_named(record: Dataset) -> None:
    m = measured(record, np.zeros(3))
    with pytest.raises(ValueError, match="no signal given"):
        body_velocities()
    with pytest.raises(ValueError, match=r"angular rates \[p q r\] need imu_rates, or attitude together with t"):
        body_velocities(dvl_velocity=m["dvl"])
    with pytest.raises(ValueError, match=r"linear velocities \[u v w\] need dvl_velocity or ned_velocity"):
        body_velocities(imu_rates=m["imu"], attitude=m["att"], depth_rate=m["zdot"])
    with pytest.raises(ValueError, match="a NED velocity needs the attitude"):
        body_velocities(ned_velocity=m["ned"], imu_rates=m["imu"])
    with pytest.raises(ValueError, match="removing a current needs the attitude"):
        body_velocities(dvl_velocity=m["dvl"], imu_rates=m["imu"], current=CURRENT)
    with pytest.raises(ValueError, match="dvl_rotation is not a rotation matrix"):
        body_velocities(dvl_velocity=m["dvl"], imu_rates=m["imu"], dvl_rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match=r"imu_rotation must be a finite 3x3"):
        body_velocities(dvl_velocity=m["dvl"], imu_rates=m["imu"], imu_rotation=np.eye(2))
    with pytest.raises(ValueError, match=r"imu_rates has 599 rows, the other signals 600"):
        body_velocities(dvl_velocity=m["dvl"], imu_rates=m["imu"][1:])
    with pytest.raises(ValueError, match=r"dvl_velocity must have shape \(n, 3\), got \(600, 2\)"):
        body_velocities(dvl_velocity=m["dvl"][:, :2], imu_rates=m["imu"])
    with pytest.raises(ValueError, match="dvl_offset must be 3 finite numbers"):
        body_velocities(dvl_velocity=m["dvl"], imu_rates=m["imu"], dvl_offset=[0.1, 0.2])
    with pytest.raises(ValueError, match="dvl_track must be one of"):
        body_velocities(dvl_velocity=m["dvl"], imu_rates=m["imu"], dvl_track="ground")
    with pytest.raises(ValueError, match="heave from the depth needs t"):
        body_velocities(dvl_velocity=m["dvl"], imu_rates=m["imu"], attitude=m["att"], depth=record.states[:, 8])
    with pytest.raises(ValueError, match="heave from the depth rate needs the attitude"):
        body_velocities(dvl_velocity=m["dvl"], imu_rates=m["imu"], depth_rate=m["zdot"])
    with pytest.raises(ValueError, match="t must be finite and strictly increasing"):
        body_rates_from_attitude(m["att"], record.t[::-1])
