"""The observer's contact release on its own: the same measurements, two observers (issue 14).

    python benchmarks/observer_release.py --a fixtures/deployment_contain.json \
        --throws 100 --seed 8 --outward-pokes 0.2 --sigmas 4 --frames 3

Each throw (bench_workspace's: start from ``default_rng([seed, i, 1])``, noise from
``default_rng([seed, i])``) is simulated once under deployment A with the observer of the
default config in the loop (release off), its joints logged at every servo tick. Its logged
camera blobs (triangulated as the loop does), microphone events and joints are then fed to
two fresh observers (pipeline.observer_deliver.LiveObserver: per tick, the due measurements,
the due microphone events, the blade constraint with the joints measured at the tick, then
the tick's joints and logged reference into its joint ring, the loop's order and calls, so
the ring is the loop's exactly), one with the release off and one with it on (``--sigmas``, ``--frames``:
pipeline.params.Observer.contact_release_sigmas / _frames), and both estimates are compared
with the truth at the truth log's own samples (the same samples for both; no interpolation
of the truth). Samples are classed by the truth: ``in contact``, ``low over the blade`` (in
flight, centre 2-80 mm above the blade as measured, moving along its normal slower than
1.25 m/s, so rising no more than 8 cm), ``other flight``. Printed per class and observer:
samples, RMS height error above the blade [mm], RMS normal velocity error [m/s], RMS position
error [mm], share of samples whose estimate is held in contact. The release-off replay is
checked against the observer the loop ran (its logged posterior at the measurement times):
the median, 99 % and largest position difference are printed, so a replay that drifts from
the loop is seen. The microphone events are handed in at the ticks the loop delivered them,
in its order (the loop's in-memory trace, Segment.mic_delivered; it was inferred from the
nearest true bounce before). No recordings are written.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from ingest.deployment import read_deployment  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline.controller import deployment_law  # noqa: E402
from pipeline.observer import predict  # noqa: E402
from pipeline.observer_deliver import LiveObserver  # noqa: E402
from pipeline.params import SimConfig  # noqa: E402
from pipeline.robot import blade_normal  # noqa: E402
from pipeline.segments import concat  # noqa: E402
from pipeline.simulator import EpisodeRunner, draw_throw  # noqa: E402

CLASSES = ("in contact", "low over the blade", "other flight")
LOW_M = (0.002, 0.08)
LOW_SPEED_MPS = 1.25


def measurements(segs, calib) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(capture times [s], positions (n, 3) [m], ok) of the stereo measurements, triangulated
    from the logged blobs as the loop does (ok: both cameras found the ball)."""
    b0, b1 = concat(segs, "blobs", 0), concat(segs, "blobs", 1)
    K, D, R, T = calib.K, calib.D, calib.R, calib.t
    X = np.full((len(b0), 3), np.nan)
    ok = b0["found"] & b1["found"]
    for i in np.where(ok)[0]:
        x0, y0 = cam.undistort_normalized(K[0], D[0], *b0["uv_px"][i])
        x1, y1 = cam.undistort_normalized(K[1], D[1], *b1["uv_px"][i])
        X[i] = cam.triangulate(R[0], T[0], R[1], T[1], x0, y0, x1, y1)
    return b0["t_s"], X, ok


def replay(segs, cfg: SimConfig, calib, q0: np.ndarray, qd0: np.ndarray, sigmas: float, frames: int):
    """The observer replayed over the episode's logged sensing (module docstring; the joints
    logged at every tick, q0, qd0 (3,): the joints at the start): (estimates (n, 6) at the
    truth samples, held in contact (n,) bool, posterior (m, 6) at the measurement times)."""
    obsp = cfg.observer._replace(contact_release_sigmas=sigmas, contact_release_frames=float(frames))
    g = cfg.physics.gravity_mps2
    truth, joints, heard = concat(segs, "truth"), concat(segs, "joints"), concat(segs, "mic_delivered")
    t_k, X, ok = measurements(segs, calib)
    live = LiveObserver.of(dataclasses.replace(cfg, observer=obsp))
    o = live.ob
    dt = cfg.robot.servo_dt_s
    q, qd = np.array(q0, float), np.array(qd0, float)
    est = np.full((len(truth), 6), np.nan)
    held = np.zeros(len(truth), dtype=bool)
    post = np.full((len(t_k), 6), np.nan)
    k = m = j = 0
    for tick in range(len(joints)):
        t = tick * dt
        k0 = k
        while k < len(t_k) and t_k[k] + cfg.cameras.latency_s <= t + 1e-12:
            k += 1
        m0 = m
        while m < len(heard) and heard["t_s"][m] <= t + 1e-12:   # delivered by the loop at this tick
            m += 1
        e = live.tick(t, q, qd, [(t_k[i], X[i] if ok[i] else None) for i in range(k0, k)],
                      heard["event_t_s"][m0:m])
        for p in e.posteriors:
            post[int(np.searchsorted(t_k, p.t_s))] = p.state
        while j < len(truth) and truth["t_s"][j] < t + dt - 1e-12:
            if o.tracking == 1 and o.valid == 1 and truth["t_s"][j] >= t - 1e-12:
                est[j] = predict(o, max(truth["t_s"][j], o.t_f), g)
                held[j] = o.contact == 1
            j += 1
        jr = joints[tick]   # this tick's reference, and the joints at its end
        live.remember(jr["q_ref_rad"], jr["qd_ref_radps"])
        q, qd = jr["q_rad"].copy(), jr["qd_radps"].copy()
    return est, held, post


def classes(truth, r: float) -> np.ndarray:
    """Class index (CLASSES) of every truth sample (r: the ball radius [m])."""
    out = np.full(len(truth), 2)
    for i in range(len(truth)):
        if truth["contact"][i]:
            out[i] = 0
            continue
        n = blade_normal(*truth["q_rad"][i])
        h = float(n @ truth["pos_m"][i]) - r
        if LOW_M[0] < h < LOW_M[1] and abs(float(n @ truth["vel_mps"][i])) < LOW_SPEED_MPS:
            out[i] = 1
    return out


def errors(truth, est: np.ndarray, r: float) -> np.ndarray:
    """(n, 3): height error [m], normal velocity error [m/s], position error [m] per sample."""
    out = np.full((len(truth), 3), np.nan)
    for i in range(len(truth)):
        if not np.isfinite(est[i, 0]):
            continue
        n = blade_normal(*truth["q_rad"][i])
        d = est[i] - np.concatenate((truth["pos_m"][i], truth["vel_mps"][i]))
        out[i] = (n @ d[:3], n @ d[3:], np.linalg.norm(d[:3]))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--a", required=True, help="deployment file run in the loop")
    p.add_argument("--throws", type=int, default=100)
    p.add_argument("--seed", type=int, default=8)
    p.add_argument("--outward-pokes", type=float, default=0.2, help="rate [1/s] of pokes aimed outward")
    p.add_argument("--sigmas", type=float, default=4.0, help="contact_release_sigmas of the release-on observer")
    p.add_argument("--frames", type=int, default=3, help="contact_release_frames of the release-on observer (3-8)")
    args = p.parse_args(argv)
    if not 3 <= args.frames <= 8 or not args.sigmas > 0:
        print(f"observer_release: --frames must be 3-8 and --sigmas > 0, got {args.frames}, {args.sigmas}",
              file=sys.stderr)
        return 2
    cfg = dataclasses.replace(SimConfig(), frames=False)
    cfg = dataclasses.replace(cfg, pokes=cfg.pokes._replace(rate_hz=args.outward_pokes, outward=1.0))
    if cfg.observer.contact_release_sigmas:
        raise SystemExit("observer_release: the default config must run with the release off")
    spec = read_deployment(args.a).spec
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    calib = cam.default_stereo(cfg.cameras)
    r = cfg.physics.ball_radius_m
    cls_all, err_off, err_on, held_off, held_on = [], [], [], [], []
    drift = []
    for ep in range(args.throws):
        init = draw_throw(cfg, np.random.default_rng([args.seed, ep, 1]), (0.6, 0.0), cfg.throw.radius_m)
        run = EpisodeRunner(cfg, calib, law, np.random.default_rng([args.seed, ep]), episode=ep, initial=init,
                            joint_every=1)
        q0, qd0 = run.st["q"][0].copy(), run.st["qd"][0].copy()
        segs = list(run.segments())
        truth, logged = concat(segs, "truth"), concat(segs, "observer")
        e0, h0, post0 = replay(segs, cfg, calib, q0, qd0, 0.0, args.frames)
        e1, h1, _ = replay(segs, cfg, calib, q0, qd0, args.sigmas, args.frames)
        t_k, _X, _ok = measurements(segs, calib)
        for row in logged:  # the replay against the loop's own observer at its logged times
            i = int(np.searchsorted(t_k, row["t_s"]))
            if i < len(post0) and np.isfinite(post0[i, 0]):
                drift.append(float(np.linalg.norm(post0[i, :3] - row["pos_m"])))
        cls_all.append(classes(truth, r))
        err_off.append(errors(truth, e0, r))
        err_on.append(errors(truth, e1, r))
        held_off.append(h0)
        held_on.append(h1)
    c = np.concatenate(cls_all)
    print(f"{args.a}: {args.throws} throws, seed {args.seed}, outward pokes {args.outward_pokes}/s; "
          f"release on: {args.sigmas} sigmas over {args.frames} frames")
    d = np.array(drift) * 1000
    print(f"replay (release off) against the loop's observer at {len(d)} posteriors: {np.sum(d == 0)} identical, "
          f"position difference median {np.median(d):.2f} mm, 99 % {np.quantile(d, 0.99):.2f} mm, "
          f"largest {d.max():.3g} mm")
    print(f"  {'truth sample class':22s}{'observer':>10s}{'samples':>9s}{'height mm':>11s}{'v_n m/s':>9s}"
          f"{'pos mm':>8s}{'held':>7s}")
    for ci, name in enumerate(CLASSES):
        for label, err, held in (("off", err_off, held_off), ("release", err_on, held_on)):
            e = np.concatenate(err)[c == ci]
            h = np.concatenate(held)[c == ci]
            both = np.isfinite(np.concatenate(err_off)[c == ci, 0]) & np.isfinite(np.concatenate(err_on)[c == ci, 0])
            e, h = e[both], h[both]
            rms = np.sqrt(np.mean(e ** 2, axis=0)) if len(e) else np.full(3, np.nan)
            print(f"  {name:22s}{label:>10s}{len(e):9d}{rms[0] * 1000:11.1f}{rms[1]:9.3f}{rms[2] * 1000:8.1f}"
                  f"{np.mean(h) if len(h) else math.nan:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
