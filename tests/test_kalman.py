"""The numpy Kalman filter of the step-by-step loops against filterpy's own predict and a
hand-written constant-velocity model."""

import copy

import numpy as np

from uavjax.sim import kalman


def test_forecast_is_filterpys_predict_and_leaves_the_filter_alone():
    dt, q = 2.0, 0.3
    R = np.diag([4.0, 4.0, 1.0, 1.0])
    kf = kalman.constant_velocity([10.0, -5.0, 3.0, 1.0], R, dt, kalman.white_acceleration(2, dt, q), R,
                                  measure_velocity=True)
    kf.update(np.array([12.0, -4.0, 2.5, 1.5]))
    before = kf.x.copy(), kf.P.copy()
    means, covs = kalman.forecast(kf, 3)
    np.testing.assert_array_equal(kf.x, before[0])
    np.testing.assert_array_equal(kf.P, before[1])
    reference = copy.deepcopy(kf)
    for k in range(4):
        np.testing.assert_allclose(means[k], reference.x, rtol=1e-12)
        np.testing.assert_allclose(covs[k], reference.P, rtol=1e-12)
        reference.predict()
    # the model by hand: x moves by v dt; Q of a white-acceleration density q
    np.testing.assert_allclose(means[1][:2], means[0][:2] + dt * means[0][2:], rtol=1e-12)
    np.testing.assert_allclose([kf.Q[0, 0], kf.Q[0, 2], kf.Q[2, 2]], [q * dt**3 / 3, q * dt**2 / 2, q * dt])


def test_position_only_reports():
    kf = kalman.constant_velocity([0.0, 0.0, 0.0, 0.0], np.eye(4), 1.0, np.zeros((4, 4)), np.eye(2) * 0.25,
                                  measure_velocity=False)
    assert kf.H.shape == (2, 4) and np.array_equal(kf.H, np.hstack([np.eye(2), np.zeros((2, 2))]))
    kf.update(np.array([1.0, 2.0]))
    # one scalar update per axis: gain P/(P+R) = 1/1.25 on the position, none on the velocity
    np.testing.assert_allclose(kf.x, [0.8, 1.6, 0.0, 0.0])
