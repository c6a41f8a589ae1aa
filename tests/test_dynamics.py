"""Dynamics against scipy's matrix exponential and the closed-form rollout."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from uavjax.sim.dynamics import (
    VehicleLimits,
    box_bound_residual,
    box_penetration,
    discretize,
    force_residual,
    rollout,
    signed_box_distance,
    speed_residual,
)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("damping", [0.0, 0.7])
def test_discretisation_equals_scipy_expm(dim, damping):
    dt, mass = 0.8, 2.5
    ad, bd = discretize(dim, dt, mass, damping)
    n = 2 * dim
    a = np.zeros((n, n))
    a[:dim, dim:] = np.eye(dim)
    a[dim:, dim:] = -damping / mass * np.eye(dim)
    b = np.vstack([np.zeros((dim, dim)), np.eye(dim) / mass])
    aug = np.zeros((n + dim, n + dim))
    aug[:n, :n], aug[:n, n:] = a, b
    e = scipy.linalg.expm(aug * dt)
    np.testing.assert_allclose(ad, e[:n, :n], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(bd, e[:n, n:], rtol=1e-12, atol=1e-12)
    if damping == 0:  # the closed form of docs/models.md, "Dynamics"
        np.testing.assert_allclose(bd[:dim], dt**2 / (2 * mass) * np.eye(dim), atol=1e-14)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), steps=st.integers(1, 12), damping=st.sampled_from([0.0, 0.3]))
def test_rollout_equals_closed_form(seed, steps, damping):
    rng = np.random.default_rng(seed)
    ad, bd = (np.asarray(m) for m in discretize(3, 1.0, 2.0, damping))
    s0 = rng.normal(size=6) * 10
    u = rng.normal(size=(steps, 3)) * 5
    states = np.asarray(rollout(jnp.asarray(ad), jnp.asarray(bd), jnp.asarray(s0), jnp.asarray(u)))
    for t in range(steps + 1):
        want = np.linalg.matrix_power(ad, t) @ s0
        want = want + sum(np.linalg.matrix_power(ad, t - 1 - k) @ bd @ u[k] for k in range(t))
        np.testing.assert_allclose(states[t], want, rtol=1e-10, atol=1e-9)


def test_speed_and_force_residuals_follow_the_hgon():
    lim = VehicleLimits(v_min=5.0, v_max=35.0, vz_min=-5, vz_max=5, f_max=20.0, n_faces=16)
    # a face normal of the 16-gon points along +y (h = 16): speed 40 along y exceeds by 5
    assert float(speed_residual(jnp.array([0.0, 40.0, 0.0]), lim)) == pytest.approx(5.0)
    assert float(speed_residual(jnp.array([0.0, 20.0, 0.0]), lim)) == 0.0
    assert float(speed_residual(jnp.array([0.0, 3.0, 0.0]), lim)) == pytest.approx(2.0)  # below v_min
    assert float(speed_residual(jnp.array([0.0, 20.0, 7.0]), lim)) == pytest.approx(2.0)  # climb too fast
    # between two faces the H-gon reaches a little past the circle: 35/cos(π/16)
    corner = 35.0 / np.cos(np.pi / 16)
    angle = np.pi / 16  # halfway between the faces at 0 and 2π/16 from +y
    v = corner * np.array([np.sin(angle), np.cos(angle), 0.0])
    assert float(speed_residual(jnp.asarray(v), lim)) == pytest.approx(0.0, abs=1e-9)
    assert float(force_residual(jnp.array([25.0, 0.0, 30.0]), lim)) == pytest.approx(5.0 + 10.0)


def test_box_residuals_against_brute_force():
    rng = np.random.default_rng(0)
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([10.0, 20.0, 5.0])
    p = rng.uniform(-10, 30, size=(500, 3))
    inside = np.all((p > lo) & (p < hi), -1)
    depth = np.where(inside, np.min(np.minimum(p - lo, hi - p), -1), 0.0)
    np.testing.assert_allclose(box_penetration(jnp.asarray(p), lo, hi), depth, atol=1e-12)
    nearest = np.clip(p, lo, hi)
    signed = np.where(inside, -depth, np.linalg.norm(p - nearest, axis=-1))
    np.testing.assert_allclose(signed_box_distance(jnp.asarray(p), lo, hi), signed, atol=1e-12)
    out = np.sum(np.maximum(lo - p, 0) + np.maximum(p - hi, 0), -1)
    np.testing.assert_allclose(box_bound_residual(jnp.asarray(p), lo, hi), out, atol=1e-12)
