"""Batched Kalman tracking vs filterpy in a Python loop, on the same ADS-B reports.

10,000 scenarios × 4 intruders × 60 reports, 3-D constant-velocity model fusing position
and velocity reports (the eval default). Ours: `track_batch` over the whole batch,
time-major, estimates only (`keep_cov=False`) and, reported beside it, with the
covariance history kept. Reference: `filterpy.kalman.KalmanFilter` with the same F, Q, H, R and prior, one
filter per track, predict then (if a report arrived) update at every step, storing x.
filterpy is timed on a subset of scenarios and its rate scaled; both outputs are
compared on that subset. The same for the IMM (`tracking=imm`, its default modes):
`track_batch` against filterpy's `IMMEstimator` with the same mode filters, switching
matrix and prior (`kalman.imm_estimator`), one per track. Last line: ratio=…
ours_per_s=… filterpy_per_s=… max_err_m=… imm_ratio=… imm_per_s=… imm_filterpy_per_s=…
imm_max_err_m=…

    python -m uavjax.bench.tracking [--scenarios 10000] [--reference 100]
"""

from __future__ import annotations

import argparse
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=10_000)
    parser.add_argument("--intruders", type=int, default=4)
    parser.add_argument("--reports", type=int, default=60)
    parser.add_argument("--reference", type=int, default=100, help="scenarios run through filterpy")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)

    import jax
    import numpy as np
    from filterpy.kalman import KalmanFilter

    from uavjax.sim.adsb import AdsbConfig, sample_reports
    from uavjax.sim.scenario import ScenarioConfig, sample
    from uavjax.sim.tracking import TrackerConfig, axis_models, prior_cov, track_batch

    n, n_int, T = args.scenarios, args.intruders, args.reports
    scen_cfg = ScenarioConfig(horizon=T - 1, n_intruders=(n_int, n_int), n_uavs=(1, 1))
    adsb = AdsbConfig()
    tracker = TrackerConfig(gate=0.0)  # filterpy's filter has no innovation gate: the same filter on both sides
    dim = scen_cfg.dim
    key = jax.random.key(0)
    scenarios = sample(key, scen_cfg, n)
    truth = jax.numpy.swapaxes(scenarios.intruder, 1, 2)  # (n, I, T, 6)
    keys = jax.random.split(jax.random.key(1), n * n_int).reshape(n, n_int)
    one = lambda k, x: sample_reports(k, adsb, scen_cfg.dt, x)
    # time-major, as the tracker takes them: (T, n, I, d)
    reports = jax.jit(jax.vmap(jax.vmap(one, out_axes=1), out_axes=1))(keys, truth)
    jax.block_until_ready(reports)
    model = axis_models(tracker, scen_cfg.dt, adsb.pos_sigma(dim), adsb.vel_sigma(dim))

    def ours(keep_cov):
        out = track_batch(tracker, model, reports.pos, reports.vel, reports.received, keep_cov=keep_cov)
        return jax.block_until_ready(out)

    timings = {}
    for keep_cov in (False, True):
        t0 = time.perf_counter()
        ours(keep_cov)
        compile_s = time.perf_counter() - t0
        runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            est = ours(keep_cov)
            runs.append(time.perf_counter() - t0)
        timings[keep_cov] = (min(runs), compile_s)
        if not keep_cov:
            estimates = np.moveaxis(np.asarray(est.position), 0, 2)  # (n, I, T, d)

    # filterpy: the full 6-state filter, state ordered [x, vx, y, vy, z, vz].
    pos = np.moveaxis(np.asarray(reports.pos, np.float64), 0, 2)  # (n, I, T, d)
    vel = np.moveaxis(np.asarray(reports.vel, np.float64), 0, 2)
    rec = np.moveaxis(np.asarray(reports.received), 0, 2)
    k = tracker.order
    nx = dim * k
    F = np.zeros((nx, nx))
    Q = np.zeros((nx, nx))
    H = np.zeros((2 * dim, nx))
    R = np.zeros((2 * dim, 2 * dim))
    P0 = np.zeros((nx, nx))
    for a in range(dim):
        s = slice(a * k, (a + 1) * k)
        F[s, s] = model.F
        Q[s, s] = np.asarray(model.Q[a])
        H[2 * a : 2 * a + 2, s] = model.H
        R[2 * a : 2 * a + 2, 2 * a : 2 * a + 2] = np.asarray(model.R[a])
        P0[s, s] = np.asarray(prior_cov(tracker))
    m = min(args.reference, n)
    ref = np.zeros((m, n_int, T, dim))
    t0 = time.perf_counter()
    for i in range(m):
        for j in range(n_int):
            kf = KalmanFilter(dim_x=nx, dim_z=2 * dim)
            kf.F, kf.Q, kf.H, kf.R, kf.P = F, Q, H, R, P0.copy()
            got = rec[i, j]
            origin = pos[i, j, np.argmax(got)] if got.any() else np.zeros(dim)
            x = np.zeros(nx)
            x[0::k] = origin
            kf.x = x
            for t in range(T):
                kf.predict()
                if got[t]:
                    kf.update(np.stack([pos[i, j, t], vel[i, j, t]], -1).ravel())
                ref[i, j, t] = kf.x[0::k]
    ref_s = time.perf_counter() - t0
    ref_per_s = m / ref_s
    max_err = float(np.max(np.abs(estimates[:m] - ref)))

    # the IMM, both sides without the innovation gate
    from uavjax.sim.kalman import imm_estimator, imm_step

    imm_cfg = TrackerConfig(model="imm", gate=0.0)
    imm_model = axis_models(imm_cfg, scen_cfg.dt, adsb.pos_sigma(dim), adsb.vel_sigma(dim))
    run_imm = lambda: jax.block_until_ready(
        track_batch(imm_cfg, imm_model, reports.pos, reports.vel, reports.received, keep_cov=False))
    t0 = time.perf_counter()
    run_imm()
    imm_compile_s = time.perf_counter() - t0
    imm_runs = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        imm_est = run_imm()
        imm_runs.append(time.perf_counter() - t0)
    imm_estimates = np.moveaxis(np.asarray(imm_est.position), 0, 2)  # (n, I, T, d)
    m_imm = max(1, m // 4)  # filterpy's IMM runs a filter per mode: a quarter of the subset
    imm_ref = np.zeros((m_imm, n_int, T, dim))
    P0_axis = np.asarray(prior_cov(imm_cfg))
    t0 = time.perf_counter()
    for i in range(m_imm):
        for j in range(n_int):
            got = rec[i, j]
            est = imm_estimator(imm_model, P0_axis, pos[i, j, np.argmax(got)] if got.any() else np.zeros(dim), True)
            for t in range(T):
                z = np.concatenate([pos[i, j, t, :2], vel[i, j, t, :2], pos[i, j, t, 2:], vel[i, j, t, 2:]])
                imm_step(est, z if got[t] else None)
                imm_ref[i, j, t] = est.x[[0, 1, 4][:dim]]
    imm_ref_s = time.perf_counter() - t0
    imm_per_s = n / min(imm_runs)
    imm_ref_per_s = m_imm / imm_ref_s
    imm_err = float(np.max(np.abs(imm_estimates[:m_imm] - imm_ref)))

    ours_s, compile_s = timings[False]
    ours_per_s = n / ours_s
    cov_per_s = n / timings[True][0]
    print(f"scenarios={n} intruders={n_int} reports={T} backend={jax.default_backend()}")
    print(f"ours: {ours_s * 1e3:.1f} ms ({ours_per_s:,.0f} scenarios/s; compile {compile_s:.1f} s)")
    print(f"ours with covariance history: {timings[True][0] * 1e3:.1f} ms ({cov_per_s:,.0f} scenarios/s)")
    print(f"filterpy: {m} scenarios in {ref_s:.2f} s ({ref_per_s:,.1f} scenarios/s)")
    print(f"max |ours - filterpy| position estimate: {max_err:.2e} m (float32 vs float64)")
    print(f"IMM ({imm_model.n_modes} modes): ours {min(imm_runs) * 1e3:.1f} ms ({imm_per_s:,.0f} scenarios/s; "
          f"compile {imm_compile_s:.1f} s); filterpy IMMEstimator: {m_imm} scenarios in {imm_ref_s:.2f} s "
          f"({imm_ref_per_s:,.2f} scenarios/s); max |ours - filterpy| {imm_err:.2e} m")
    print(
        f"ratio={ours_per_s / ref_per_s:.1f} ours_per_s={ours_per_s:.0f} filterpy_per_s={ref_per_s:.1f} "
        f"max_err_m={max_err:.2e} ours_cov_per_s={cov_per_s:.0f} imm_ratio={imm_per_s / imm_ref_per_s:.1f} "
        f"imm_per_s={imm_per_s:.0f} imm_filterpy_per_s={imm_ref_per_s:.2f} imm_max_err_m={imm_err:.2e}"
    )


if __name__ == "__main__":
    main()
