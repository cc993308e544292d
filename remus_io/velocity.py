"""Body velocities ``[u v w p q r]`` from what vehicles actually log: DVL, IMU, attitude, navigation.

The REMUS model's states are the body velocities nu = [u v w p q r] (body axes x forward,
y starboard, z down, relative to the water) and the pose eta = [x y z phi theta psi] (NED, zyx
Euler angles), :mod:`remus_env.dynamics`. A vehicle's log rarely holds nu itself: it holds a DVL's
velocity in the DVL's own axes at the DVL's position, gyro rates in the IMU's axes, an attitude and
perhaps a navigation solution's NED velocity. :func:`body_velocities` turns those into nu with the
rigid-body kinematics (Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2021,
chapters 2 and 6), the equations written beside the code:

- rotations: ``R(Theta) = Rz(psi) Ry(theta) Rx(phi)`` takes body vectors into NED,
  ``p_dot_ned = R(Theta) v_body`` (the linear part of the kinematics ``eta_dot = J(eta) nu`` of
  :func:`remus_env.dynamics.kinematics`, vectorised here: :func:`rotation_body_to_ned`); a sensor's
  mount rotation ``R_s`` takes that sensor's axes into body axes, ``x_body = R_s x_sensor``;
- angular rates (the same at every point of a rigid body): ``omega = R_imu omega_imu``; without an
  IMU, from the attitude's time derivative, ``omega = T(Theta)^-1 Theta_dot``, i.e.
  ``p = phi_dot - sin(theta) psi_dot``, ``q = cos(phi) theta_dot + sin(phi) cos(theta) psi_dot``,
  ``r = -sin(phi) theta_dot + cos(phi) cos(theta) psi_dot`` (:func:`body_rates_from_attitude`; a
  numerical derivative, second-order, ``np.gradient``);
- a DVL at lever arm ``r`` (body axes, from the body origin, m) measures the velocity of its own
  point, ``v_dvl = R_dvl^T (v + omega x r)``, hence the lever-arm correction
  ``v = R_dvl v_dvl - omega x r``;
- a NED (navigation) velocity: ``v = R(Theta)^T v_ned``;
- both the DVL's bottom track and a navigation solution are over the ground; the model's nu is
  through the water. With an ocean current ``V_c`` (NED) known: ``v = R^T (v_ned - V_c)``, and
  for a bottom-track DVL ``v = R_dvl v_dvl - omega x r - R^T V_c`` (a water-track DVL,
  ``dvl_track="water"``, needs no current);
- heave from the depth rate when neither gives w (a DVL without vertical beam solution, a
  dropout): the third row of ``p_dot_ned = R v + V_c``, ``z_dot = -sin(theta) u +
  cos(theta) sin(phi) v + cos(theta) cos(phi) w + V_c,z``, solved for w.

Decisions: each of u, v, w comes from the first source that has it at that sample: the DVL, then
the NED velocity, then (w only) the depth rate; so DVL dropouts (NaN rows, lost bottom lock) are
filled from the navigation solution where there is one, and NaN is returned where no source has
a value (the timeline code treats NaN as missing). A NaN in one DVL component does not spoil the
others when the mount rotation keeps them apart (zero entries of ``R_dvl`` are skipped, not
multiplied: ``0 * NaN`` would be NaN). Rotation matrices are checked to be rotations (orthonormal,
determinant +1, to 1e-6). Everything is SI: m, m/s, rad, rad/s, s.

ROS logs (REP 103) use ENU earth and FLU body axes (x forward, y left, z up). Convert before
calling: :func:`ned_from_enu` for earth-frame vectors (``[y, x, -z]``), :func:`frd_from_flu` for
body-frame vectors (``[x, -y, -z]``; or give :data:`FLU_TO_FRD` as the sensor's mount rotation),
:func:`attitude_from_ros` for a ROS orientation's zyx angles (``phi = roll``, ``theta = -pitch``,
``psi = pi/2 - yaw``: ``R_ned_frd = T R_enu_flu diag(1, -1, -1)`` with ``T`` the ENU-to-NED swap).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: the mount rotation of a sensor whose axes are ROS's forward-left-up (into forward-right-down)
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])
DVL_TRACKS = ("bottom", "water")


def ned_from_enu(v: Any) -> np.ndarray:
    """Earth-frame vectors (n, 3) from ENU (east, north, up; ROS REP 103) into NED: ``[y, x, -z]``."""
    a = np.asarray(v, dtype=np.float64)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def frd_from_flu(v: Any) -> np.ndarray:
    """Body-frame vectors (n, 3) from FLU (forward, left, up; ROS REP 103) into FRD: ``[x, -y, -z]``."""
    a = np.asarray(v, dtype=np.float64)
    return np.stack([a[..., 0], -a[..., 1], -a[..., 2]], axis=-1)


def attitude_from_ros(roll: Any, pitch: Any, yaw: Any) -> np.ndarray:
    """``[phi theta psi]`` (n, 3) of the REMUS NED/FRD convention from the zyx angles of a ROS
    orientation (FLU body in an ENU world, e.g. ``"/imu:orientation.roll"`` etc. of
    :func:`remus_io.bag.read_bag`): ``phi = roll``, ``theta = -pitch``, ``psi = pi/2 - yaw``
    (``psi`` is continuous where ``yaw`` is).
    """
    r, p, y = (np.asarray(x, dtype=np.float64).reshape(-1) for x in (roll, pitch, yaw))
    return np.column_stack([r, -p, np.pi / 2 - y])


def rotation_body_to_ned(attitude: Any) -> np.ndarray:
    """``R(Theta) = Rz(psi) Ry(theta) Rx(phi)`` (n, 3, 3): body vectors into NED (Fossen eq. 2.18).

    :param attitude: ``[phi theta psi]`` [rad] (n, 3) or (3,)
    """
    a = np.asarray(attitude, dtype=np.float64).reshape(-1, 3)
    sphi, cphi = np.sin(a[:, 0]), np.cos(a[:, 0])
    sth, cth = np.sin(a[:, 1]), np.cos(a[:, 1])
    spsi, cpsi = np.sin(a[:, 2]), np.cos(a[:, 2])
    R = np.empty((a.shape[0], 3, 3))
    R[:, 0, 0] = cpsi * cth
    R[:, 0, 1] = -spsi * cphi + cpsi * sth * sphi
    R[:, 0, 2] = spsi * sphi + cpsi * cphi * sth
    R[:, 1, 0] = spsi * cth
    R[:, 1, 1] = cpsi * cphi + sphi * sth * spsi
    R[:, 1, 2] = -cpsi * sphi + sth * spsi * cphi
    R[:, 2, 0] = -sth
    R[:, 2, 1] = cth * sphi
    R[:, 2, 2] = cth * cphi
    return R


def body_rates_from_attitude(attitude: Any, t: Any) -> np.ndarray:
    """``[p q r]`` (n, 3) from the attitude's time derivative: ``omega = T(Theta)^-1 Theta_dot``.

    The heading is unwrapped first; the derivative is ``np.gradient`` (second order inside, at
    the ends too), so the result is as good as the sampling: exact rates come from a gyro.

    :param attitude: ``[phi theta psi]`` [rad] (n, 3), n >= 3
    :param t: sample times [s] (n,), increasing
    """
    a = _columns(attitude, 3, "attitude")
    times = _times(t, a.shape[0])
    if a.shape[0] < 3:
        raise ValueError(f"attitude rates need at least 3 samples, got {a.shape[0]}")
    a = a.copy()
    a[:, 2] = np.unwrap(a[:, 2])
    d = np.gradient(a, times, axis=0, edge_order=2)
    phi, theta = a[:, 0], a[:, 1]
    p = d[:, 0] - np.sin(theta) * d[:, 2]
    q = np.cos(phi) * d[:, 1] + np.sin(phi) * np.cos(theta) * d[:, 2]
    r = -np.sin(phi) * d[:, 1] + np.cos(phi) * np.cos(theta) * d[:, 2]
    return np.column_stack([p, q, r])


def _columns(x: Any, width: int, name: str, n: "int | None" = None) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == width and n is not None:
        a = np.broadcast_to(a, (n, width))
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name} must have shape (n, {width}), got {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} has {a.shape[0]} rows, the other signals {n}")
    return a


def _times(t: Any, n: int) -> np.ndarray:
    times = np.asarray(t, dtype=np.float64).reshape(-1)
    if times.shape[0] != n:
        raise ValueError(f"t has {times.shape[0]} samples, the signals {n}")
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("t must be finite and strictly increasing")
    return times


def _rotation(R: Any, name: str) -> np.ndarray:
    if R is None:
        return np.eye(3)
    m = np.asarray(R, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be a finite 3x3 rotation matrix, got shape {m.shape}")
    if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or not np.isclose(np.linalg.det(m), 1.0, atol=1e-6):
        raise ValueError(f"{name} is not a rotation matrix (orthonormal with determinant +1): {m.tolist()}")
    return m


def _rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R v`` row by row, ``R`` (3, 3) or (n, 3, 3), skipping zero entries so a NaN stays in its component."""
    Rn = np.broadcast_to(R, (v.shape[0], 3, 3))
    terms = np.where(Rn == 0.0, 0.0, Rn * v[:, None, :])
    return terms.sum(axis=2)


def body_velocities(*, dvl_velocity: Any = None, dvl_rotation: Any = None, dvl_offset: Any = None,
                    dvl_track: str = "bottom", imu_rates: Any = None, imu_rotation: Any = None,
                    attitude: Any = None, ned_velocity: Any = None, current: Any = None,
                    depth: Any = None, depth_rate: Any = None, t: Any = None) -> np.ndarray:
    """The body velocities ``[u v w p q r]`` (n, 6) from logged signals (equations: module docstring).

    All signals are sampled at the same n times (resample them first, e.g. with
    :mod:`remus_io.timeline`); NaN marks a missing value.

    :param dvl_velocity: the DVL's velocity in its own axes [m/s] (n, 3)
    :param dvl_rotation: the DVL mount, DVL axes into body axes (3, 3); default identity
    :param dvl_offset: the DVL's position in body axes from the body origin [m] (3,); default 0
    :param dvl_track: ``"bottom"`` (over the ground: ``current`` is removed) or ``"water"``
    :param imu_rates: gyro rates in the IMU's axes [rad/s] (n, 3)
    :param imu_rotation: the IMU mount, IMU axes into body axes (3, 3); default identity
    :param attitude: ``[phi theta psi]`` [rad] (n, 3): needed for a NED velocity, a current, the
        depth rate, and for the rates when there is no IMU (then with ``t``)
    :param ned_velocity: velocity over the ground in NED [m/s] (n, 3), e.g. a navigation solution
    :param current: the ocean current in NED [m/s], (3,) or (n, 3); default none
    :param depth: depth [m] (n,), differentiated over ``t`` when ``depth_rate`` is not given
    :param depth_rate: the depth's time derivative [m/s] (n,)
    :param t: sample times [s] (n,): for derivatives (rates from attitude, depth rate from depth)
    :returns: (n, 6) float64 ``[u v w p q r]``
    :raises ValueError: a signal of the wrong shape, a mount matrix that is not a rotation, or a
        velocity that no given signal determines (the message says what is needed)
    """
    if dvl_track not in DVL_TRACKS:
        raise ValueError(f"dvl_track must be one of {DVL_TRACKS}, got {dvl_track!r}")
    given = [(name, x) for name, x in (("dvl_velocity", dvl_velocity), ("ned_velocity", ned_velocity),
                                        ("imu_rates", imu_rates), ("attitude", attitude)) if x is not None]
    if not given:
        raise ValueError("no signal given: body velocities need dvl_velocity or ned_velocity (with attitude), and "
                         "imu_rates or attitude with t")
    if dvl_velocity is None and ned_velocity is None:
        raise ValueError("linear velocities [u v w] need dvl_velocity or ned_velocity (with attitude)")
    n = _columns(given[0][1], 3, given[0][0]).shape[0]
    att = None if attitude is None else _columns(attitude, 3, "attitude", n)
    R = None if att is None else rotation_body_to_ned(att)

    # angular rates: omega = R_imu omega_imu, or T(Theta)^-1 Theta_dot
    if imu_rates is not None:
        omega = _rotate(_rotation(imu_rotation, "imu_rotation"), _columns(imu_rates, 3, "imu_rates", n))
    elif att is not None and t is not None:
        omega = body_rates_from_attitude(att, t)
    else:
        raise ValueError("angular rates [p q r] need imu_rates, or attitude together with t")

    vc = None
    if current is not None:
        vc = _columns(current, 3, "current", n)
        if R is None:
            raise ValueError("removing a current needs the attitude (to rotate it into body axes)")
    vc_body = None if vc is None or R is None else np.einsum("nji,nj->ni", R, vc)  # R^T V_c

    linear = np.full((n, 3), np.nan)
    if dvl_velocity is not None:
        r = np.zeros(3) if dvl_offset is None else np.asarray(dvl_offset, dtype=np.float64).reshape(-1)
        if r.shape != (3,) or not np.all(np.isfinite(r)):
            raise ValueError(f"dvl_offset must be 3 finite numbers (m, body axes), got {np.asarray(dvl_offset).tolist()}")
        # v = R_dvl v_dvl - omega x r  (the DVL sees v + omega x r at its point)
        v = _rotate(_rotation(dvl_rotation, "dvl_rotation"), _columns(dvl_velocity, 3, "dvl_velocity", n))
        v = v - np.cross(omega, r)
        if dvl_track == "bottom" and vc_body is not None:
            v = v - vc_body  # over the ground -> through the water
        linear = v
    if ned_velocity is not None:
        if R is None:
            raise ValueError("a NED velocity needs the attitude to be rotated into body axes")
        vn = _columns(ned_velocity, 3, "ned_velocity", n)
        if vc is not None:
            vn = vn - vc
        v = np.einsum("nji,nj->ni", R, vn)  # v = R^T (v_ned - V_c)
        linear = np.where(np.isnan(linear), v, linear)
    if depth_rate is not None or depth is not None:
        if att is None:
            raise ValueError("heave from the depth rate needs the attitude")
        if depth_rate is not None:
            zdot = np.asarray(depth_rate, dtype=np.float64).reshape(-1)
        else:
            if t is None:
                raise ValueError("heave from the depth needs t (or give depth_rate)")
            z = np.asarray(depth, dtype=np.float64).reshape(-1)
            zdot = np.gradient(z, _times(t, z.shape[0]), edge_order=2)
        if zdot.shape[0] != n:
            raise ValueError(f"the depth (rate) has {zdot.shape[0]} samples, the other signals {n}")
        if vc is not None:
            zdot = zdot - vc[:, 2]
        phi, theta = att[:, 0], att[:, 1]
        # z_dot = -sin(theta) u + cos(theta) sin(phi) v + cos(theta) cos(phi) w  ->  w
        w = (zdot + np.sin(theta) * linear[:, 0] - np.cos(theta) * np.sin(phi) * linear[:, 1]) \
            / (np.cos(theta) * np.cos(phi))
        linear[:, 2] = np.where(np.isnan(linear[:, 2]), w, linear[:, 2])
    return np.column_stack([linear, omega])
