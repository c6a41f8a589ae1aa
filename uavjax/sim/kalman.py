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


def imm_estimator(model, prior_cov, first_report, use_velocity: bool):
    """filterpy's `IMMEstimator` with the modes of an `imm.ImmModel` on the full state
    [px, py, vx, vy(, pz, vz)] (the vertical CV in every mode), started like
    `tracking.track`: at the first report (d,) with zero velocity, the per-axis prior
    `prior_cov` (2, 2) on every axis. It reports position, and velocity with `use_velocity`."""
    from filterpy.kalman import IMMEstimator

    dim = len(first_report)
    n = 4 + 2 * (dim == 3)
    P0 = np.asarray(prior_cov, float)
    H = list(range(4 if use_velocity else 2)) + ([4, 5] if use_velocity else [4]) * (dim == 3)
    R = list(np.asarray(model.R, float))
    if dim == 3:
        R += list(np.diag(np.asarray(model.vertical.R[0], float)))
    filters = []
    for j in range(model.n_modes):
        F, Q, P = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
        F[:4, :4], Q[:4, :4] = model.F[j], model.Q[j]
        for axis in ([0, 2], [1, 3]) + (([4, 5],) if dim == 3 else ()):
            P[np.ix_(axis, axis)] = P0
        if dim == 3:
            F[4:, 4:], Q[4:, 4:] = model.vertical.F, np.asarray(model.vertical.Q[0], float)
        kf = KalmanFilter(dim_x=n, dim_z=len(H))
        kf.F, kf.Q, kf.P, kf.H, kf.R = F, Q, P, np.eye(n)[H], np.diag(R)
        p = np.asarray(first_report, float)
        kf.x = np.concatenate([p[:2], [0.0, 0.0]] + ([[p[2], 0.0]] if dim == 3 else []))
        filters.append(kf)
    return IMMEstimator(filters, np.array(model.initial), np.array(model.switching))


def imm_step(est, report=None):
    """One step of `imm_estimator`: predict, then update with `report` (the measurement
    vector) or, where none came, take the predicted mode probabilities (predict-only, as
    `imm.track` does; filterpy would otherwise keep the last posterior's)."""
    est.predict()
    if report is not None:
        est.update(report)
    else:
        est.mu = est.cbar.copy()
        est._compute_mixing_probabilities()
        est._compute_state_estimate()
