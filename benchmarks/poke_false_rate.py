"""Poke detection's false-fire rate and its registration delay with the noise AT the
filter's meas_sigma_m (issue 14; pipeline.observer, ``[observer] poke_gate``).

    python benchmarks/poke_false_rate.py --flights 2000 --seed 1 --gates 0,5,7,8,9,10

The simulator's triangulated noise in high flight is below meas_sigma_m (about 8 / 4 / 5 mm
per axis against 12 mm), so its false-fire rate says little about a rig whose meas_sigma_m
is calibrated. Here the measurements are the true ballistic positions plus Gaussian noise of
sd ``--noise-ratio`` x meas_sigma_m per axis (1: the noise the filter assumes), at 60 Hz,
fed straight to the observer's kernel (pipeline.observer.start_track / update_position, the
default [observer] settings but the gate), far from any blade (so nothing keeps the detector
quiet). Each flight: start near (0.6, 0, 1.0) m, velocity uniform in [-0.5, 0.5]^2 x [0, 2]
m/s, 1 s long. Printed per gate:

- false fires per second of flight on unpoked flights (the fires counted by the observer,
  n_pokes), with the nominal figure 60 x P(chi2_3 > gate)^2 x P(two isotropic directions
  within 60 degrees = 1/4);
- on the same flights poked at 0.5 s by 0.6 m/s at 48 degrees up (the rig's poke), the
  median and 90th percentile of the time until the estimate's velocity has taken in half of
  the jump (truth at the measurement's own time), and the share registered within 0.25 s.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from pipeline.observer import new_observer, predict, start_track, update_position  # noqa: E402
from pipeline.params import SimConfig  # noqa: E402

RATE_HZ = 60.0
T_FLIGHT_S = 1.0
T_POKE_S = 0.5
DV_MPS = np.array([0.4, 0.0, 0.45])   # 0.6 m/s, 48 degrees up


def chi2_3_sf(x: float) -> float:
    """P(chi-square with 3 degrees of freedom > x) (closed form)."""
    return math.erfc(math.sqrt(x / 2.0)) + math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)


def flight(rng: np.random.Generator, g: float, dv: np.ndarray | None):
    """(times (n,) [s], true positions (n, 3) [m], true velocities (n, 3) [m/s])."""
    p0 = np.array([0.6, 0.0, 1.0]) + rng.uniform(-0.1, 0.1, 3)
    v0 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.0, 2.0)])
    t = np.arange(0.0, T_FLIGHT_S, 1.0 / RATE_HZ)
    tt = t[:, None]
    p = p0 + v0 * tt - 0.5 * g * np.array([0.0, 0.0, 1.0]) * tt ** 2
    v = v0 + np.zeros_like(tt) - g * np.array([0.0, 0.0, 1.0]) * tt
    if dv is not None:
        after = t > T_POKE_S
        tau = (t[after] - T_POKE_S)[:, None]
        p[after] += dv * tau
        v[after] += dv
    return t, p, v


def run(gate: float, flights: int, seed: int, noise_ratio: float, dv: np.ndarray | None):
    """(fires, seconds of flight, registration delays [s] (inf: never)) over the flights."""
    cfg = SimConfig()
    obsp, g = cfg.observer, cfg.physics.gravity_mps2
    sigma = obsp.meas_sigma_m * noise_ratio
    rng = np.random.default_rng(seed)
    fires, seconds, delays = 0, 0.0, []
    for _ in range(flights):
        t, p, v = flight(rng, g, dv)
        X = p + rng.normal(0.0, sigma, p.shape)
        arr = new_observer().view(np.recarray)
        ob = arr[0]
        start_track(ob, t[0], X[0], obsp.meas_sigma_m, 2.0)
        delay = math.inf
        for k in range(1, len(t)):
            update_position(ob, t[k], X[k], obsp.meas_sigma_m, obsp.accel_sigma_mps2, g, 0.15, gate)
            if dv is not None and t[k] > T_POKE_S and delay == math.inf:
                v_est = predict(ob, max(t[k], ob.t_f), g)[3:]
                if (v_est - (v[k] - dv)) @ dv / (dv @ dv) >= 0.5:
                    delay = t[k] - T_POKE_S
        fires += int(ob.n_pokes)
        seconds += t[-1] - t[0]
        delays.append(delay)
    return fires, seconds, np.array(delays)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flights", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--gates", default="0,5,7,8,9,10", help="comma-separated poke_gate values (0: off)")
    ap.add_argument("--noise-ratio", type=float, default=1.0, help="measurement noise sd / meas_sigma_m")
    args = ap.parse_args(argv)
    gates = [float(x) for x in args.gates.split(",")]
    if any(not 0.0 <= x <= 16.3 for x in gates):
        print("poke_false_rate: --gates: each gate must be in [0, 16.3]", file=sys.stderr)
        return 2
    print(f"{args.flights} flights of {T_FLIGHT_S} s at {RATE_HZ:.0f} Hz, seed {args.seed}, noise "
          f"{args.noise_ratio} x meas_sigma_m ({SimConfig().observer.meas_sigma_m * args.noise_ratio * 1000:.1f} mm/axis)")
    print(f"  {'gate':>5s}{'false fires/s':>15s}{'nominal/s':>11s}{'fires':>7s}"
          f"{'poke: median':>14s}{'90 %':>8s}{'<= 0.25 s':>11s}")
    for gate in gates:
        fires, secs, _ = run(gate, args.flights, args.seed, args.noise_ratio, None)
        _f, _s, d = run(gate, args.flights, args.seed, args.noise_ratio, DV_MPS)
        nominal = RATE_HZ * chi2_3_sf(gate) ** 2 * 0.25 if gate > 0 else 0.0
        med, p90 = np.quantile(d, 0.5), np.quantile(d, 0.9)
        print(f"  {gate:5.1f}{fires / secs:15.4f}{nominal:11.4f}{fires:7d}{med * 1000:11.0f} ms"
              f"{p90 * 1000:5.0f} ms{np.mean(d <= 0.25):11.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
