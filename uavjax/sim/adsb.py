"""ADS-B surveillance: the report model (recordings are read by `recording`).

Report model (docs/models.md, "ADS-B report model"): reports at `rate_hz`, position noise from the NACp category
(a 95 % horizontal bound, EPU, turned into a per-axis σ), velocity noise from NACv,
latency, bursty dropouts (a two-state Gilbert channel) and optional outliers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

# DO-260B: NACp -> 95 % horizontal position bound (EPU), m.
NACP_EPU_M = {1: 18520.0, 2: 7408.0, 3: 3704.0, 4: 1852.0, 5: 926.0, 6: 555.6, 7: 185.2, 8: 92.6, 9: 30.0, 10: 10.0, 11: 3.0}
# NACp 10 and 11 also bound the vertical error (VEPU, 95 %), m.
NACP_VEPU_M = {10: 15.0, 11: 4.0}
# DO-260B: NACv -> 95 % horizontal velocity error, m/s, and vertical, m/s (50, 15, 5, 1.5 ft/s).
NACV_HORIZONTAL_MS = {1: 10.0, 2: 3.0, 3: 1.0, 4: 0.3}
NACV_VERTICAL_MS = {1: 15.24, 2: 4.572, 3: 1.524, 4: 0.4572}
# A 95 % radius of a circular 2-D Gaussian is sqrt(-2 ln 0.05) σ = 2.4477 σ; 1-D: 1.96 σ.
R95_2D = math.sqrt(-2.0 * math.log(0.05))
R95_1D = 1.959963984540054

FT = 0.3048
KT = 1852.0 / 3600.0
SOURCES = ("model", "recorded")


@dataclass(frozen=True)
class AdsbConfig:
    """Static report-model settings.

    rate_hz: report rate; nacp / nacv: accuracy categories; vertical_epu_m: 95 % vertical
    bound when NACp < 10 gives none (GVA 2 = 45 m); latency_s: age of each report;
    dropout_rate: long-run fraction of reports lost; burst_length_s: mean length of a
    loss burst (the minimum, 1 / (1 - dropout_rate) reports, is i.i.d. loss);
    outlier_prob, outlier_scale: chance of a gross position error and its σ multiple.
    source: "model" draws the reports from the true tracks by the model above;
    "recorded" takes the replay family's recording's own reports (its times, gaps and
    values: `recorded_reports`), the model then only gives the tracker its noise levels.
    """

    rate_hz: float = 1.0
    nacp: int = 9
    nacv: int = 2
    vertical_epu_m: float = 45.0
    latency_s: float = 0.0
    dropout_rate: float = 0.05
    burst_length_s: float = 3.0
    outlier_prob: float = 0.0
    outlier_scale: float = 10.0
    source: str = "model"

    def __post_init__(self):
        if self.source not in SOURCES:
            raise ValueError(f"adsb.source: must be one of {SOURCES}, got {self.source!r}")
        if self.nacp not in NACP_EPU_M:
            raise ValueError(f"adsb.nacp: must be an integer 1..11, got {self.nacp!r}")
        if self.nacv not in NACV_HORIZONTAL_MS:
            raise ValueError(f"adsb.nacv: must be an integer 1..4, got {self.nacv!r}")
        if not self.rate_hz > 0:
            raise ValueError(f"adsb.rate_hz: must be > 0, got {self.rate_hz}")
        if not 0 <= self.dropout_rate < 1:
            raise ValueError(f"adsb.dropout_rate: must lie in [0, 1), got {self.dropout_rate}")
        if not 0 <= self.outlier_prob <= 1:
            raise ValueError(f"adsb.outlier_prob: must lie in [0, 1], got {self.outlier_prob}")
        if self.latency_s < 0:
            raise ValueError(f"adsb.latency_s: must be >= 0, got {self.latency_s}")
        if not self.vertical_epu_m > 0:
            raise ValueError(f"adsb.vertical_epu_m: must be > 0, got {self.vertical_epu_m}")

    def pos_sigma(self, dim: int) -> np.ndarray:
        """(dim,) m per-axis position σ."""
        h = NACP_EPU_M[self.nacp] / R95_2D
        v = NACP_VEPU_M.get(self.nacp, self.vertical_epu_m) / R95_1D
        return np.array([h, h, v][:dim])

    def vel_sigma(self, dim: int) -> np.ndarray:
        """(dim,) m/s per-axis velocity σ."""
        h = NACV_HORIZONTAL_MS[self.nacv] / R95_2D
        v = NACV_VERTICAL_MS[self.nacv] / R95_1D
        return np.array([h, h, v][:dim])

    def period_steps(self, dt: float) -> int:
        """Steps between reports; the rate must divide the step rate."""
        period = 1.0 / (self.rate_hz * dt)
        if period < 1 - 1e-9 or abs(period - round(period)) > 1e-6:
            raise ValueError(
                f"adsb.rate_hz: 1 / (rate_hz · dt) must be a whole number of steps, got {period:g} (dt = {dt:g} s)"
            )
        return int(round(period))

    def channel(self, dt: float) -> tuple[float, float]:
        """Gilbert channel (p good->lost, p lost->good) per report."""
        if self.dropout_rate == 0:
            return 0.0, 1.0
        reports_per_burst = self.burst_length_s * self.rate_hz
        min_burst = 1.0 / (1.0 - self.dropout_rate)
        if reports_per_burst < min_burst - 1e-9:
            raise ValueError(
                f"adsb.burst_length_s: must be >= {min_burst / self.rate_hz:g} s for dropout_rate "
                f"{self.dropout_rate:g}, got {self.burst_length_s:g}"
            )
        p_recover = 1.0 / reports_per_burst
        p_lose = p_recover * self.dropout_rate / (1.0 - self.dropout_rate)
        return p_lose, p_recover


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Reports:
    """ADS-B reports on the step grid; steps without a report have received = False.

    Time-major like `Scenario.intruder` (what the tracker scans over): pos (T+1, ..., d) m
    reported position; vel (T+1, ..., d) m/s reported velocity; received (T+1, ...) bool.
    `sample_reports` makes those of one aircraft, (T+1, d).
    """

    pos: jax.Array
    vel: jax.Array
    received: jax.Array


def report_noise(key, n: int, dim: int, dtype=None) -> jax.Array:
    """The standard-normal draws (n, 2, d) of the position and velocity noise that
    `sample_reports(key, ...)` makes (the same numbers)."""
    _, _, _, k_pos, k_vel, _, _ = jax.random.split(key, 7)
    dtype = dtype or jax.dtypes.canonicalize_dtype(float)
    return jnp.stack([jax.random.normal(k_pos, (n, dim), dtype), jax.random.normal(k_vel, (n, dim), dtype)], 1)


def sample_reports(key, cfg: AdsbConfig, dt: float, truth: jax.Array, noise: jax.Array | None = None) -> Reports:
    """Reports of ONE intruder from its true track `truth` (T+1, 2d) [p m, v m/s];
    `noise` (T+1, 2, d): the position and velocity noise as standard normals (default:
    drawn from `key`, `report_noise`), scaled here by the NACp and NACv σ."""
    n, two_d = truth.shape
    dim = two_d // 2
    period = cfg.period_steps(dt)
    p_lose, p_recover = cfg.channel(dt)
    k_phase, k_chan, k_init, _, _, k_out, k_outn = jax.random.split(key, 7)  # 3, 4: report_noise
    phase = jax.random.randint(k_phase, (), 0, period)
    on_schedule = (jnp.arange(n) - phase) % period == 0

    # The channel advances once per scheduled report, so burst lengths count reports.
    stationary_lost = p_lose / (p_lose + p_recover)
    lost0 = jax.random.uniform(k_init) < stationary_lost
    u = jax.random.uniform(k_chan, (n,))

    def advance(lost, inputs):
        u_t, scheduled = inputs
        flip = jnp.where(lost, u_t < p_recover, u_t < p_lose)
        new = jnp.where(scheduled, lost ^ flip, lost)
        return new, new

    _, lost = jax.lax.scan(advance, lost0, (u, on_schedule))
    received = on_schedule & ~lost

    p_true, v_true = truth[:, :dim], truth[:, dim:]
    sp = jnp.asarray(cfg.pos_sigma(dim), truth.dtype)
    sv = jnp.asarray(cfg.vel_sigma(dim), truth.dtype)
    noise = report_noise(key, n, dim, truth.dtype) if noise is None else noise.astype(truth.dtype)
    outlier = jax.random.uniform(k_out, (n, 1)) < cfg.outlier_prob
    gross = jax.random.normal(k_outn, (n, dim), truth.dtype) * sp * cfg.outlier_scale
    pos = p_true - cfg.latency_s * v_true + jnp.where(outlier, gross, noise[:, 0] * sp)
    vel = v_true + noise[:, 1] * sv
    return Reports(pos=pos, vel=vel, received=received)


def recorded_reports(truth: jax.Array, reported: jax.Array) -> Reports:
    """The recording's own reports of intruders replayed from it: truth (T+1, ..., 2d),
    whose values at the steps with a report ARE the reports (`replay.on_grid`), and
    reported (T+1, ...) those steps."""
    dim = truth.shape[-1] // 2
    return Reports(pos=truth[..., :dim], vel=truth[..., dim:], received=reported)
