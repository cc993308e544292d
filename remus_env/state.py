"""Named indices of the 12-element REMUS 100 state ``[u v w p q r x y z phi theta psi]``.

SI units and radians, NED earth frame, body axes x forward / y starboard / z down (see
:mod:`remus_env.dynamics`). Use these instead of raw numbers: ``states[:, Z]`` is the depth,
``states[:, POSE]`` the pose, ``states[:, VELOCITIES]`` the body velocities.
"""

from __future__ import annotations

#: one index per state component
U, V, W, P, Q, R, X, Y, Z, PHI, THETA, PSI = range(12)

VELOCITIES = slice(U, R + 1)  # nu = [u v w p q r], body frame
LINEAR_VELOCITIES = slice(U, W + 1)  # [u v w] [m/s]
ANGULAR_RATES = slice(P, R + 1)  # [p q r] [rad/s]
POSITION = slice(X, Z + 1)  # [x y z] north, east, down [m]
ATTITUDE = slice(PHI, PSI + 1)  # [phi theta psi] zyx Euler angles [rad]
POSE = slice(X, PSI + 1)  # eta = [x y z phi theta psi]

STATE_NAMES = ("u", "v", "w", "p", "q", "r", "x", "y", "z", "phi", "theta", "psi")
STATE_UNITS = ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s", "m", "m", "m", "rad", "rad", "rad")
