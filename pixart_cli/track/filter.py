"""The per-robot constant-velocity extended Kalman filter of ``pixart track``.

State ``[x, y, theta, vx, vy, omega]`` (m, rad, m/s, rad/s) in the calibration's reference frame, at
the robot's LED height. Assumptions (say so when they fail):

- between two samples the robot moves with constant velocity and turn rate, disturbed by white
  acceleration noise (``ACCEL_SIGMA`` m/s^2 per axis, ``ANG_ACCEL_SIGMA`` rad/s^2), i.e. speeds
  change smoothly; a robot that bumps into something is followed after a few samples, not at once;
- each LED sighting is the LED's true floor-plane position at the robot's LED height plus
  independent isotropic noise (pixel noise times range over focal length, see ``track.stage``);
  the calibration itself is taken as exact (its covariance is not propagated);
- the robot drives along its heading (differential drive), so when no outer LED is seen and it
  moves faster than ``MOTION_HEADING_SPEED``, the direction of motion (or its opposite, whichever is
  nearer) is a measurement of the heading with ``MOTION_HEADING_SIGMA``;
- the LEDs are rigid on the robot's +x axis at the offsets the rig gives.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

ACCEL_SIGMA = 3.0
ANG_ACCEL_SIGMA = 12.0
MOTION_HEADING_SPEED = 0.08
MOTION_HEADING_SIGMA = 0.15


def _q_shape() -> tuple[Array, Array, Array]:
    q = np.array([ACCEL_SIGMA, ACCEL_SIGMA, ANG_ACCEL_SIGMA]) ** 2
    a, b, c = np.zeros((6, 6)), np.zeros((6, 6)), np.zeros((6, 6))
    for i in range(3):
        a[i, i] = q[i]
        b[i, i + 3] = b[i + 3, i] = q[i]
        c[i + 3, i + 3] = q[i]
    return a, b, c


_Q_SHAPE = _q_shape()
_Q_CACHE: dict[int, Array] = {}


def _q(dt: float) -> Array:
    """Process noise for a step of ``dt`` s (cached per 0.1 ms: samples come at a few steps)."""
    key = round(dt * 1e4)
    q = _Q_CACHE.get(key)
    if q is None:
        d = key / 1e4
        q = _Q_SHAPE[0] * d ** 4 / 4 + _Q_SHAPE[1] * d ** 3 / 2 + _Q_SHAPE[2] * d ** 2
        if len(_Q_CACHE) < 100_000:
            _Q_CACHE[key] = q
    return q


def wrap(a: float) -> float:
    """Angle into (-pi, pi]."""
    return -((-a + math.pi) % (2 * math.pi) - math.pi)


class RobotFilter:
    """EKF for one robot (see the module's assumptions)."""

    def __init__(self, t: float, x: float, y: float, theta: float, sigma_xy: float,
                 sigma_theta: float) -> None:
        self.t = t
        self.s = np.array([x, y, theta, 0.0, 0.0, 0.0])
        self.P = np.diag([sigma_xy ** 2, sigma_xy ** 2, sigma_theta ** 2, 0.5 ** 2, 0.5 ** 2, 2.0 ** 2])

    def predicted(self, t: float) -> tuple[Array, Array]:
        """State and covariance predicted to ``t`` (not stored)."""
        dt = max(t - self.t, 0.0)
        if dt == 0.0:
            return self.s.copy(), self.P.copy()
        s = self.s.copy()
        s[:3] += dt * s[3:]
        P = self.P.copy()  # F P F' with F = [[I, dt I], [0, I]], done by blocks
        P[:3, :] += dt * P[3:, :]
        P[:, :3] += dt * P[:, 3:]
        P += _q(dt)
        return s, P

    def take(self, t: float, s: Array, P: Array) -> None:
        """Adopt a prediction made by :meth:`predicted` for ``t``."""
        self.t, self.s, self.P = t, s, P

    def predict(self, t: float) -> None:
        if t > self.t:
            self.s, self.P = self.predicted(t)
            self.t = t

    @staticmethod
    def led_positions(s: Array, offsets: Array) -> Array:
        """(L, 2) plane positions of the LEDs for state ``s``."""
        c, sn = math.cos(s[2]), math.sin(s[2])
        out = np.empty((len(offsets), 2))
        out[:, 0] = s[0] + offsets * c
        out[:, 1] = s[1] + offsets * sn
        return out

    def update_leds(self, offsets: Array, z: Array, sigma: Array) -> None:
        """Fuse LED sightings: offsets (K,) m, positions z (K, 2) m, isotropic sigmas (K,) m.

        The measurement model touches only x, y and theta, so the gain is built from the first
        three columns of P (a 2K x 3 Jacobian instead of 2K x 6)."""
        s = self.s
        c, sn = math.cos(s[2]), math.sin(s[2])
        K = len(offsets)
        H = np.zeros((2 * K, 3))
        H[0::2, 0] = 1.0
        H[1::2, 1] = 1.0
        H[0::2, 2] = -offsets * sn
        H[1::2, 2] = offsets * c
        innov = np.empty(2 * K)
        innov[0::2] = z[:, 0] - (s[0] + offsets * c)
        innov[1::2] = z[:, 1] - (s[1] + offsets * sn)
        PHt = self.P[:, :3] @ H.T  # (6, 2K)
        S = H @ PHt[:3]
        S[np.diag_indices(2 * K)] += np.repeat(sigma ** 2, 2)
        Kg = np.linalg.solve(S, PHt.T).T  # (6, 2K)
        self.s = s + Kg @ innov
        P = self.P - Kg @ PHt.T
        self.P = (P + P.T) / 2
        self.s[2] = wrap(float(self.s[2]))

    def update_heading(self, theta: float, sigma: float) -> None:
        H = np.zeros((1, 6))
        H[0, 2] = 1.0
        self._update(np.array([wrap(theta - self.s[2])]), H, np.array([[sigma ** 2]]))

    def motion_heading(self) -> float | None:
        """The heading the motion implies (the branch nearer the estimate), or None when too slow."""
        vx, vy = self.s[3], self.s[4]
        speed = math.hypot(vx, vy)
        sigma_v = math.sqrt(max(self.P[3, 3] + self.P[4, 4], 0.0))
        if speed < max(MOTION_HEADING_SPEED, 3.0 * sigma_v):
            return None
        a = math.atan2(vy, vx)
        return a if abs(wrap(a - self.s[2])) <= math.pi / 2 else wrap(a + math.pi)

    def motion_heading_sigma(self) -> float:
        """Sigma of :meth:`motion_heading`: the velocity's direction uncertainty, at least
        MOTION_HEADING_SIGMA (robots do not drive exactly along their axis)."""
        speed = max(math.hypot(self.s[3], self.s[4]), 1e-6)
        sigma_v = math.sqrt(max(self.P[3, 3] + self.P[4, 4], 0.0))
        return max(MOTION_HEADING_SIGMA, sigma_v / speed)

    def reset_heading(self, theta: float, sigma: float) -> None:
        """Take ``theta`` as the heading (a fresh sighting while the estimate was lost), forgetting
        the heading's correlations with the rest of the state."""
        self.s[2] = wrap(theta)
        self.P[2, :] = 0.0
        self.P[:, 2] = 0.0
        self.P[5, :] = 0.0
        self.P[:, 5] = 0.0
        self.P[2, 2] = sigma ** 2
        self.P[5, 5] = 2.0 ** 2

    def _update(self, innov: Array, H: Array, R: Array) -> None:
        PHt = self.P @ H.T
        S = H @ PHt + R
        Kg = np.linalg.solve(S, PHt.T).T
        self.s = self.s + Kg @ innov
        P = self.P - Kg @ S @ Kg.T
        self.P = (P + P.T) / 2
        self.s[2] = wrap(float(self.s[2]))

    def mahalanobis2(self, offsets: float, z: Array, sigma: float, s: Array, P: Array) -> float:
        """Squared Mahalanobis distance of one LED sighting from the prediction ``s``, ``P``."""
        c, sn = math.cos(s[2]), math.sin(s[2])
        o = offsets
        p00, p01, p02, p11, p12, p22 = (float(P[0, 0]), float(P[0, 1]), float(P[0, 2]), float(P[1, 1]),
                                        float(P[1, 2]), float(P[2, 2]))
        a = p00 - 2 * o * sn * p02 + o * o * sn * sn * p22 + sigma ** 2
        d_ = p11 + 2 * o * c * p12 + o * o * c * c * p22 + sigma ** 2
        b = p01 + o * c * p02 - o * sn * p12 - o * o * sn * c * p22
        dx, dy = z[0] - s[0] - offsets * c, z[1] - s[1] - offsets * sn
        det = a * d_ - b * b
        return float((d_ * dx * dx - 2 * b * dx * dy + a * dy * dy) / det)
