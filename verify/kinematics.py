"""The vehicle model both halves share: the exact per-axis zero-order hold (thesis 3.23)
and the H-gons that bound speed and force (3.30, 3.33). No Problem here: `problem`
validates with it and `constraints` builds on it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np


@dataclass(frozen=True)
class AxisDynamics:
    """One step of one axis: p' = p + a_pv v + b_p f, v' = a_vv v + b_v f (exact rationals)."""

    a_pv: Fraction
    a_vv: Fraction
    b_p: Fraction
    b_v: Fraction


def axis_dynamics(dt: float, mass: float, damping: float) -> AxisDynamics:
    """Zero-order hold of p' = v, v' = (f - D v)/m over dt (thesis 3.23)."""
    if damping == 0:
        dt_, m = Fraction(dt), Fraction(mass)
        return AxisDynamics(a_pv=dt_, a_vv=Fraction(1), b_p=dt_ * dt_ / (2 * m), b_v=dt_ / m)
    k = damping / mass
    one_minus_e = -math.expm1(-k * dt)
    return AxisDynamics(
        a_pv=Fraction(one_minus_e / k),
        a_vv=Fraction(1.0 - one_minus_e),
        b_p=Fraction((dt - one_minus_e / k) / (k * mass)),
        b_v=Fraction(one_minus_e / (k * mass)),
    )


def hgon(n_faces: int) -> np.ndarray:
    """(H, 2) face normals of the speed and force H-gons (thesis 3.30, 3.33)."""
    angle = 2 * np.pi * np.arange(1, n_faces + 1) / n_faces
    return np.stack([np.sin(angle), np.cos(angle)], axis=-1)


def hgon_axis_extent(n_faces: int, radius: float) -> np.ndarray:
    """(2,) the largest |x| and |y| inside the H-gon {u: a_h·u <= radius}: at a vertex."""
    a = hgon(n_faces)
    b = np.roll(a, -1, axis=0)
    det = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    vertices = radius * np.stack([(b[:, 1] - a[:, 1]) / det, (a[:, 0] - b[:, 0]) / det], axis=-1)
    return np.abs(vertices).max(axis=0) * (1 + 1e-9)  # outward, so a bound stays valid
