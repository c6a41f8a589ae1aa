"""One numpy Kalman filter (filterpy) for the loops that go one step at a time: the
receding-horizon loop and the online grid planner. The batched JAX filter of the
encounter pipeline is `tracking`; both are the linear Kalman filter of thesis 3.2.1
(predict x' = F x, P' = F P Fᵀ + Q; update with gain K = P Hᵀ (H P Hᵀ + R)⁻¹)."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter


def constant_velocity(x, P, dt: float, Q, R, measure_velocity: bool) -> KalmanFilter:
    """A constant-velocity filter on x = [p, v] (2·dim,) from the estimate (x, P): F moves
    p by v dt; reports measure p, and v too when `measure_velocity` (ADS-B's velocity)."""
    x = np.asarray(x, float)
    dim = len(x) // 2
    eye = np.eye(dim)
    kf = KalmanFilter(dim_x=2 * dim, dim_z=2 * dim if measure_velocity else dim)
    kf.F = np.block([[eye, dt * eye], [0 * eye, eye]])
    kf.H = np.eye(2 * dim) if measure_velocity else np.hstack([eye, 0 * eye])
    kf.Q, kf.R = np.asarray(Q, float), np.asarray(R, float)
    kf.x, kf.P = x.copy(), np.asarray(P, float).copy()
    return kf


def white_acceleration(dim: int, dt: float, q: float) -> np.ndarray:
    """(2·dim, 2·dim) the process noise of a white-acceleration density q m²/s³ over dt."""
    eye = np.eye(dim)
    return np.block([[dt**3 / 3 * q * eye, dt**2 / 2 * q * eye], [dt**2 / 2 * q * eye, dt * q * eye]])


def forecast(kf: KalmanFilter, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The filter's predictions from now on, without changing it: means (steps+1, 2·dim) and
    covariances (steps+1, 2·dim, 2·dim), row 0 the current estimate."""
    x, P = kf.x.copy(), kf.P.copy()
    means, covs = [], []
    for _ in range(steps + 1):
        means.append(x.copy())
        covs.append(P.copy())
        x, P = kf.F @ x, kf.F @ P @ kf.F.T + kf.Q
    return np.array(means), np.array(covs)
