"""Re-estimation benchmark: detection speed per frame encoding, accuracy against the truth,
impacts, relabel agreement, and the whole ``dpp estimate`` stage with 1 and 2 workers.

Prints figures only (no asserts). Run: .venv/bin/python benchmarks/bench_estimate.py
[--quick] [--episodes N] [--seeds 303,404] [--only 2b,3] [--estimator-restitution E] [--no-pool] [--side-oracle]. Speeds are medians of repeated runs on ONE core unless said.

1. detection + triangulation: frames (one camera image each) per second, decoding the
   payload (raw / PNG / JPEG q90 as recorded), the whole-frame search and, per stereo
   pair, undistortion and triangulation; goal >= 3,000 frames/s with the default JPEG.
2. accuracy on simulated episodes (default throws, frames through JPEG q90): RMSE of the
   re-estimated position and velocity over the online observer's on the same samples
   (observer valid, state supported), overall, 2..100 ms after impacts and 0..100 ms, in
   contact; the same from the blob channel. 2b: 200 probe episodes and 40 ordinary throws
   (blob channel, fresh seeds: 303 and 404 unless --seeds): support of every states row, the worst supported one
   (goal: none beyond 5 cm), first impacts found incl. short first flights (goal >= 95 %),
   the same-sample ratios per kind of run (goals <= 1/2 position, <= 1/3 velocity), the velocity
   window 0..100 ms after impacts by time since the true impact. The restitution is pooled over
   each run (the palm probes, the catch probes, the ordinary throws: rx.RunRestitution, as
   dpp estimate pools a run's episodes) in episode order; --no-pool: per episode.
3. impacts with 5 % microphone misses and 0.5 false alarms per second: found, timing,
   false alarms rejected.
4. relabel: agreement with a perfect observer and with the default one, causes.
5. the stage: ``estimate_dataset`` on a freshly ingested dataset (frames, JPEG; 32 throws in
   8 recordings), simulated seconds per wall second with 1 worker and 2 (spawn processes),
   taking turns 3 times, medians, and the speed-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import test_reestimate as T  # noqa: E402  (the simulated-episode helpers of the tests)
from ingest.recording.frames import decode_frame, encode_frame  # noqa: E402
from pipeline import camera as cam  # noqa: E402
from pipeline import reestimate as rx  # noqa: E402
from pipeline.params import SimConfig  # noqa: E402

HAND_TUNED = ROOT / "fixtures" / "thresholds_hand_tuned.json"


def detection_speed(repeats: int) -> dict[str, float]:
    """Frames per second of decode + whole-frame search + (per pair) triangulation."""
    cfg = SimConfig()
    calib = cam.default_stereo(cfg.cameras)
    from ingest.stages.simulate import hot_pixels
    from pipeline.params import Thresholds
    from pipeline.simulator import EpisodeRunner

    run = EpisodeRunner(cfg, calib, Thresholds(), np.random.default_rng([5, 0]), hot_pixels=hot_pixels(cfg, 5))
    frames = np.concatenate([s.frames.copy() for s in run.segments()])[:300]
    n, _, h, w = frames.shape
    params = rx.EstimateConfig.from_config(cfg)
    out = {}
    for enc in ("raw", "png", "jpeg"):
        payloads = [[encode_frame(frames[i, c], enc, 90) for c in range(2)] for i in range(n)]
        buf = np.empty((2, n, h, w), dtype=np.uint8)

        def once() -> float:
            t0 = time.perf_counter()
            for i in range(n):
                for c in range(2):
                    buf[c, i] = decode_frame(payloads[i][c], enc, w, h)
            found = np.zeros((n, 2), bool)
            uv = np.zeros((n, 2, 2))
            for c in range(2):
                f, u, v = rx.detect_frames(buf[c], params.threshold_dn, params.min_pixels)
                found[:, c], uv[:, c, 0], uv[:, c, 1] = f, u, v
            rx.triangulate_detections(np.zeros(n), found, uv, calib, params)
            return 2 * n / (time.perf_counter() - t0)

        once()
        out[enc] = float(np.median([once() for _ in range(repeats)]))
    # the search alone (already decoded frames)
    t0 = time.perf_counter()
    for _ in range(repeats):
        for c in range(2):
            rx.detect_frames(np.ascontiguousarray(frames[:, c]), params.threshold_dn, params.min_pixels)
    out["search_only_us"] = (time.perf_counter() - t0) / (repeats * 2 * n) * 1e6
    return out


def accuracy(n: int) -> None:
    eps = tuple(range(n))
    for name, cfg, blobs in (("frames (JPEG q90)", T.CFG, False),
                             ("blob channel (no frames)", dataclasses.replace(T.CFG, frames=False), True)):
        a = T.accuracy(eps, cfg, use_blobs=blobs)
        print(f"  {name}, {n} episodes: position / velocity RMSE over the observer's: overall "
              f"{a['pos']:.2f} / {a['vel']:.2f}; 2..100 ms after impacts {a['pos_after']:.2f} / {a['vel_after']:.2f}; "
              f"0..100 ms {a['pos_after0']:.2f} / {a['vel_after0']:.2f}; samples 0..2 ms after an impact with the "
              f"velocity of the wrong side: {a['flips']:.0%} (observer {a['obs_flips']:.0%}) of {a['n_close']}")
    # absolute figures and contact
    pe, ve, ope, ove, con = [], [], [], [], []
    for e in eps:
        ep, est = T.simulate(e), T.estimate(e)
        p = T.errors(ep, est)
        pe.append(p[0]), ve.append(p[1]), ope.append(p[2]), ove.append(p[3])
        idx, ok = T.same_samples(ep, est)  # the samples of T.errors
        con.append(ep.truth["contact"][idx][ok])
    pe, ve, ope, ove, con = map(np.concatenate, (pe, ve, ope, ove, con))
    print(f"  absolute (frames): position {T.rms(pe) * 1e3:.1f} mm (observer {T.rms(ope) * 1e3:.1f}), velocity "
          f"{T.rms(ve) * 1e3:.0f} mm/s (observer {T.rms(ove) * 1e3:.0f}); in contact: {T.rms(pe[con]) * 1e3:.1f} mm, "
          f"{T.rms(ve[con]) * 1e3:.0f} mm/s (observer {T.rms(ope[con]) * 1e3:.1f} mm, {T.rms(ove[con]) * 1e3:.0f} mm/s)")


def support_batch(n_probe: int, n_ordinary: int, seed: int, oracle: bool = False) -> None:
    """Probe episodes (half palm, half catch) and ordinary throws, blob channel, fresh seed:
    how every states row is supported, the worst supported one, the first impacts (short
    first flights apart) and the RMSE ratios on the same samples, each with its goal."""
    import test_support as S

    batch = [("palm", e) for e in range(n_probe // 2)] + [("catch", e) for e in range(n_probe - n_probe // 2)] + \
        [("ordinary", e) for e in range(n_ordinary)]
    t0 = time.perf_counter()
    f = S.batch_figures(batch, seed)
    n = sum(f["rows"].values())
    told = S.ESTIMATE_OVERRIDES.get("restitution")
    print(f"  {n_probe} probe episodes (palm, catch) + {n_ordinary} ordinary, blob channel, seed {seed}"
          + (f", the estimator told restitution {told:g} (the simulator's {S.BLOBS.physics.restitution:g})"
             if told is not None else "")
          + ("; the restitution pooled over each run (palm, catch, ordinary) in episode order" if S.RUN_POOL
             else "; the restitution per episode (not pooled)") + " "
          f"({time.perf_counter() - t0:.0f} s; {f['skipped']} episodes could not be re-estimated"
          + (f": {', '.join(f'{k} {e}' for k, e in f['skipped_episodes'])}, their frames counted as rows of support "
             f"none" if f['skipped'] else "") + ")")
    print("  states rows: " + ", ".join(f"{k} {v:,} ({v / max(n, 1):.2%}; {f['over_5cm'][k]} > 5 cm)"
                                        for k, v in f["rows"].items()))
    bad = f["over_5cm"]["measured"] + f["over_5cm"]["bridged"]
    print(f"  supported rows more than 5 cm from the truth: {bad} (goal 0); worst {f['worst_supported_m'] * 100:.1f} cm")
    (ks, ns), (kl, nl) = f["first_short"], f["first_long"]
    rj = f["first_short_mic_rejected"][0]
    print(f"  first impacts found: {(ks + kl) / max(ns + nl, 1):.1%} of {ns + nl} (goal >= 95 %); first flight < 150 ms "
          f"{ks / max(ns, 1):.1%} of {ns} (its microphone event rejected in {rj / max(ns, 1):.0%}), "
          f">= 150 ms {kl / max(nl, 1):.1%} of {nl}")
    for g, r in f["ratios"].items():
        print(f"  RMSE re-estimate / observer, same samples, {g:12s} ({r['n']:,} samples): position {r['pos']:.2f} "
              f"(goal <= 0.50), velocity {r['vel']:.2f} (goal <= 0.33); 0..100 ms after impacts ({r['n_after']:,}): "
              f"{r['pos_after']:.2f} / {r['vel_after']:.3f} (goals the same); 0..100 ms before impacts "
              f"({r['n_before']:,}): {r['pos_before']:.2f} / {r['vel_before']:.2f}")
        print(f"    {'':12s} velocity 0..100 ms after: the {r['n_first_ms']:,} samples 0..1 ms after an impact carry "
              f"{r['vel_after_first_ms_share']:.0%} of its squared error; they alone give a ratio of "
              f"{r['vel_after_first_ms_floor']:.3f}")
        print(f"    {'':12s} by time since the true impact (samples, RMSE re-estimate / observer m/s, share of the "
              "re-estimate's squared error): " + "; ".join(f"{lo}-{hi} ms {n:,} {e:.3f} / {o:.3f} ({sh:.0%})"
                                                            for lo, hi, n, e, o, sh in r["vel_after_bins"]))
    if oracle:
        side_oracle(batch, seed)


def side_oracle(batch, seed: int) -> None:
    """What limits the velocity window 0..100 ms after impacts (``--side-oracle``; diagnostics of section 2b's
    batch, from the re-estimate's output tables and the truth only). At each re-estimated impact between two
    flights matched to a true bounce (within 10 ms), the rows of its two epochs within 4 sigma of it get the
    velocity of one side's arc (the impacts table's velocity before or after, carried by gravity): the side of
    the TRUE impact time ("oracle": every arc as fitted, the impact time exact), or the side mixture of the
    estimated time and sigma as the estimator makes it ("rebuilt": a check of the reconstruction), or the side of
    the estimated time alone ("hard": no mixture), or the arc after the impact whatever the time ("after": every
    row within 4 sigma given the velocity after; the side the observer takes, below). Prints, per group, the
    window's ratio for each and the same for the window 0..100 ms BEFORE impacts (the samples whose next true
    impact is at most 100 ms away), which the side convention trades against the window after; at the samples
    0..1 ms after a matched impact the RMS velocity error of the state against that of the after arc; and the
    observer's side near impacts: of its samples within 5 ms of a true bounce whose velocity jumps by more than
    1 m/s, the share whose velocity is nearer the true velocity after the bounce (carried by gravity) than the
    one before, in bins of the time from the bounce (the observer logs a frame's state when the frame is
    delivered, a camera latency later, by when a heard impact has moved its estimate past the impact)."""
    import math

    import test_support as S
    from pipeline.segments import IMPACT_BOUNCE

    g_vec = np.array([0.0, 0.0, -S.BLOBS.physics.gravity_mps2])
    side_bins = ((-5, -2), (-2, -1), (-1, 0), (0, 1), (1, 2), (2, 5))  # ms from the true bounce
    acc: dict[str, np.ndarray] = {}
    obs_side: dict[str, np.ndarray] = {}
    top: dict[str, list] = {}  # the window's largest per-sample squared errors of the re-estimate
    for kind, e in batch:
        ep, est = S.episode(kind, e, seed)
        if est is None:
            continue
        idx, ok = T.same_samples(ep, est)
        rows = idx[ok]
        t = ep.truth["t_s"][rows]
        vt = ep.truth["vel_mps"][rows]
        vo = ep.observer["vel_mps"][ok]
        st = est.states
        v_now = st[["vx_mps", "vy_mps", "vz_mps"]].to_numpy()[rows]
        epoch = st["epoch"].to_numpy()[rows]
        t0_s = st["t_ns"].to_numpy()[0] * 1e-9 - ep.truth["t_s"][0]  # the states' clock against the truth's
        bo = ep.truth_impacts["t_s"][ep.truth_impacts["kind"] == IMPACT_BOUNCE]
        j = np.searchsorted(bo, t, side="right") - 1
        since = np.where(j >= 0, t - bo[np.maximum(j, 0)], np.inf) if len(bo) else np.full(len(t), np.inf)
        jn = np.searchsorted(bo, t, side="left")
        until = np.where(jn < len(bo), bo[np.minimum(jn, max(len(bo) - 1, 0))] - t, np.inf) if len(bo) \
            else np.full(len(t), np.inf)
        v_reb, v_orc, v_hard, v_aft = v_now.copy(), v_now.copy(), v_now.copy(), v_now.copy()
        arc_err = np.full(len(t), np.nan)
        im = est.impacts
        ev = im[~im["rejected"].to_numpy(bool) & (im["kind"] == "impact").to_numpy() &
                np.isfinite(im["sigma_s"].to_numpy(np.float64))]
        for _, r in ev.iterrows():
            te, sg = r["t_ns"] * 1e-9 - t0_s, float(r["sigma_s"])
            vb = r[["vx_before_mps", "vy_before_mps", "vz_before_mps"]].to_numpy(np.float64)
            va = r[["vx_after_mps", "vy_after_mps", "vz_after_mps"]].to_numpy(np.float64)
            if not (np.all(np.isfinite(vb)) and np.all(np.isfinite(va))) or not len(bo):
                continue
            tb = bo[int(np.argmin(np.abs(bo - te)))]
            if abs(tb - te) >= 0.01:
                continue
            near = (np.abs(t - te) < 4.0 * sg) & ((epoch == r["epoch_before"]) | (epoch == r["epoch_after"]))
            dt = (t[near] - te)[:, None]
            before, after = vb + g_vec * dt, va + g_vec * dt
            p = np.array([0.5 * math.erfc(-float(z) / math.sqrt(2.0)) for z in (t[near] - te) / sg])[:, None]
            v_reb[near] = (1.0 - p) * before + p * after
            v_orc[near] = np.where((t[near] >= tb)[:, None], after, before)
            v_hard[near] = np.where((t[near] >= te)[:, None], after, before)
            v_aft[near] = after
            first = (t >= tb) & (t - tb < 0.001)
            arc_err[first] = np.linalg.norm(va + g_vec * (t[first] - te)[:, None] - vt[first], axis=1)
        est_v = (v_now, v_reb, v_orc, v_hard, v_aft)
        err = [np.sum((v - vt) ** 2, axis=1) for v in est_v] + [np.sum((vo - vt) ** 2, axis=1)]
        first_ms = (since < 0.001) & np.isfinite(arc_err)
        win, bwin = since < 0.1, until < 0.1
        row = np.array([*(x[win].sum() for x in err), first_ms.sum(), err[0][first_ms].sum(),
                        np.nansum(arc_err[first_ms] ** 2), *(x[bwin].sum() for x in err)])
        # the observer's side: every valid observer sample within 5 ms of a true bounce jumping > 1 m/s
        side = np.zeros((len(side_bins), 2))
        tt, tv = ep.truth["t_s"], ep.truth["vel_mps"]
        o_ok = ep.observer["valid"]
        ot, ov = ep.observer["t_s"][o_ok], ep.observer["vel_mps"][o_ok]
        for tb in bo:
            ka = int(np.searchsorted(tt, tb))  # the first truth row after the bounce
            if ka < 1 or ka >= len(tt):
                continue
            kb = ka - 1
            if np.linalg.norm(tv[ka] - (tv[kb] + g_vec * (tt[ka] - tt[kb]))) <= 1.0:
                continue
            for k in np.flatnonzero(np.abs(ot - tb) < 0.005):
                kt = int(np.searchsorted(tt, ot[k] - 1e-9))
                if kt >= len(tt) or abs(tt[kt] - ot[k]) > 1e-6 or kt not in (ka, kb):
                    continue  # another event between (or no truth row at the sample)
                v_b = tv[kb] + g_vec * (tt[kt] - tt[kb])
                v_a = tv[ka] + g_vec * (tt[kt] - tt[ka])
                ms = (ot[k] - tb) * 1e3
                for q, (lo, hi) in enumerate(side_bins):
                    if lo <= ms < hi:
                        side[q] += (1.0, float(np.linalg.norm(ov[k] - v_a) < np.linalg.norm(ov[k] - v_b)))
        for grp in ("all", "ordinary" if kind == "ordinary" else "probes") + (() if kind == "ordinary" else
                                                                               (f"probe {kind}",)):
            acc[grp] = acc.get(grp, 0.0) + row
            obs_side[grp] = obs_side.get(grp, 0.0) + side
            top[grp] = sorted(top.get(grp, []) + sorted(err[0][win].tolist())[-3:])[-3:]
    names = ("as measured", "rebuilt", "side of the TRUE impact time", "hard side at the estimated time",
             "after side")
    for grp, a in acc.items():
        n_e = len(names)
        print(f"    side oracle, {grp:12s}: velocity 0..100 ms after impacts, ratio "
              + ", ".join(f"{nm} {math.sqrt(a[i] / a[n_e]):.3f}" for i, nm in enumerate(names))
              + f"; at the {int(a[n_e + 1]):,} samples 0..1 ms after a matched impact: state "
              f"{math.sqrt(a[n_e + 2] / max(a[n_e + 1], 1)):.3f} m/s RMS, after arc "
              f"{math.sqrt(a[n_e + 3] / max(a[n_e + 1], 1)):.3f}")
        b = a[n_e + 4:]
        print(f"    {'':12s}  {'':12s} 0..100 ms BEFORE impacts, ratio "
              + ", ".join(f"{nm} {math.sqrt(b[i] / b[n_e]):.3f}" for i, nm in enumerate(names)))
        tp = top[grp][::-1]
        print(f"    {'':12s}  {'':12s} the window's largest samples: the first carries {tp[0] / a[0]:.0%} of its "
              f"squared error, the three {sum(tp) / a[0]:.0%}; the ratio without the first "
              f"{math.sqrt(max(a[0] - tp[0], 0.0) / a[n_e]):.3f}, without the three "
              f"{math.sqrt(max(a[0] - sum(tp), 0.0) / a[n_e]):.3f} (how much one frame decides it)")
        sd = obs_side[grp]
        print(f"    {'':12s}  {'':12s} the observer on the after side of bounces jumping > 1 m/s: "
              + "; ".join(f"{lo}..{hi} ms {sd[q, 1] / max(sd[q, 0], 1):.0%} of {int(sd[q, 0])}"
                          for q, (lo, hi) in enumerate(side_bins)))


def impacts(n: int) -> None:
    eps = tuple(range(n))
    m = T.impact_matches(eps, T.HARSH)
    err, res, vn = m[:, 0], m[:, 1] > 0, m[:, 2]
    found = np.abs(err) < 0.01
    ok = res & found
    print(f"  {len(m)} true impacts in {n} episodes (5 % mic misses, 0.5 false alarms/s): resolvable {res.sum()}, "
          f"found {found[res].mean():.1%}; timing of the resolvable: {(np.abs(err[ok]) <= 0.002).mean():.1%} within "
          f"2 ms, RMS {T.rms(err[ok]) * 1e3:.2f} ms, 95th percentile {np.percentile(np.abs(err[ok]), 95) * 1e3:.2f} ms")
    print(f"  all impacts found (settling hops included): {found.mean():.1%}; |v_n| > 1 m/s: "
          f"{found[vn < -1].mean():.1%} of {(vn < -1).sum()}, within 2 ms {(np.abs(err[(vn < -1) & found]) <= 0.002).mean():.1%}")
    n_fa = n_rej = 0
    for e in eps:
        ep, est = T.simulate(e, T.HARSH), T.estimate(e, T.HARSH)
        ti = ep.truth_impacts["t_s"]
        for tm in ep.mic["t_s"]:
            if len(ti) and np.min(np.abs(ti - tm)) <= 0.005:
                continue
            n_fa += 1
            row = est.impacts[est.impacts["mic_t_ns"] == T.ns(tm)]
            n_rej += int(len(row) == 1 and bool(row["rejected"].iloc[0]))
    print(f"  false alarms rejected: {n_rej} of {n_fa} ({n_rej / max(n_fa, 1):.0%})")


def relabel(n: int) -> None:
    import test_relabel as R

    for perfect in (True, False):
        tot: dict[str, int] = {}
        for e in range(n):
            s = R.relabel(e, perfect=perfect).summary
            for k, v in s.items():
                tot[k] = tot.get(k, 0) + v
        causes = ", ".join(f"{k[6:]} {v}" for k, v in tot.items() if k.startswith("cause_") and v)
        print(f"  {'perfect' if perfect else 'default'} observer, {n} episodes: {tot['agree']} of {tot['samples']} "
              f"samples agree ({tot['agree'] / tot['samples']:.2%}; strict point mode {tot['exact'] / tot['samples']:.2%}); "
              f"online switches {tot['online_switches']} (to/from hold {tot['hold_switches']}), spurious "
              f"{tot['spurious_switches']}; causes: {causes or 'none'}")


def stage(episodes: int, runs: int, repeats: int) -> None:
    """Whole-stage speed on a fresh dataset of ``episodes`` throws with frames in ``runs``
    recordings of equal length: 1 worker (in-process) and 2 (a pool started and warmed
    beforehand) taking turns ``repeats`` times; medians."""
    from ingest.dataset import Dataset
    from ingest.executors import LocalExecutor
    from ingest.ingest import ingest
    from ingest.stages.estimate import estimate_dataset, warm_up
    from ingest.stages.relabel import relabel_dataset
    from ingest.stages.simulate import simulate_batch

    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "runs"
        simulate_batch(rec, episodes, 9, SimConfig(), HAND_TUNED.read_text(), workers=2,
                       per_file=max(episodes // runs, 1))
        ingest([str(rec)], str(Path(tmp) / "ds"), workers=2)
        ds = str(Path(tmp) / "ds")
        estimate_dataset(ds, Dataset(ds).run_ids[:1], force=True)  # warm-up (JIT cache load)
        pool = LocalExecutor(2)
        walls: dict[int, list[float]] = {1: [], 2: []}
        try:
            t0 = time.perf_counter()
            list(pool.run(warm_up, [None, None]))
            start_s = time.perf_counter() - t0
            for _ in range(repeats):
                s1 = estimate_dataset(ds, force=True)
                walls[1].append(s1.wall_s)
                s2 = estimate_dataset(ds, executor=pool, force=True)
                walls[2].append(s2.wall_s)
        finally:
            pool.close()
        r = relabel_dataset(ds, force=True)
        med = {w: float(np.median(v)) for w, v in walls.items()}
        for w in (1, 2):
            print(f"  dpp estimate, {w} worker(s): {s1.simulated_s:.0f} s of recordings ({s1.runs} runs, JPEG frames) "
                  f"in {med[w]:.1f} s (median of {repeats}; {min(walls[w]):.1f}-{max(walls[w]):.1f}) = "
                  f"{s1.simulated_s / med[w]:.1f} simulated s per wall s ({s1.frames / med[w]:.0f} frames/s)")
        print(f"  speed-up 1 -> 2 workers: {med[1] / med[2]:.2f}x on {os.cpu_count()} cores (goal >= 1.7; pool started "
              f"and warmed beforehand: {start_s:.1f} s, paid once per dpp estimate; load average "
              f"{os.getloadavg()[0]:.1f}); dpp relabel: {r.simulated_s / max(r.wall_s, 1e-9):.0f} s of recordings per s")


SECTIONS = ("1", "2", "2b", "3", "4", "5")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes and repeats")
    ap.add_argument("--episodes", type=int, default=0, help="episodes of the accuracy figures (default 40, quick 12)")
    ap.add_argument("--seeds", default="", help="seeds of section 2b, comma-separated (default 303,404; quick 303)")
    ap.add_argument("--estimator-restitution", type=float, default=None, metavar="E",
                    help="section 2b: tell the estimator restitution E (the simulator keeps its own, 0.7)")
    ap.add_argument("--no-pool", action="store_true",
                    help="section 2b: each episode's restitution from its own impacts and the configured prior only "
                         "(default: pooled over each run, palm / catch / ordinary, in episode order, as dpp estimate does)")
    ap.add_argument("--side-oracle", action="store_true",
                    help="section 2b: also the window with each impact's side taken at the true impact time "
                         "(diagnostics: what the impact times cost; side_oracle)")
    ap.add_argument("--only", default="", help=f"run only these sections, comma-separated ({', '.join(SECTIONS)})")
    a = ap.parse_args()
    n = a.episodes or (12 if a.quick else 40)
    only = set(x for x in a.only.split(",") if x) or set(SECTIONS)
    if not only <= set(SECTIONS):
        ap.error(f"--only: expected sections among {', '.join(SECTIONS)}, got {a.only!r}")
    try:
        seeds = tuple(int(x) for x in a.seeds.split(",") if x) or ((303,) if a.quick else (303, 404))
    except ValueError:
        ap.error(f"--seeds: expected comma-separated integers, got {a.seeds!r}")
    import test_support as S
    S.RUN_POOL = not a.no_pool
    if a.estimator_restitution is not None:
        if not 0.0 < a.estimator_restitution <= 1.0:
            ap.error(f"--estimator-restitution: expected a number in (0, 1], got {a.estimator_restitution!r}")
        S.ESTIMATE_OVERRIDES["restitution"] = a.estimator_restitution
    print(f"os.cpu_count() = {os.cpu_count()}")
    if "1" in only:
        print("1. detection + triangulation, one core (frames = single-camera images):")
        d = detection_speed(3 if a.quick else 7)
        for enc in ("raw", "png", "jpeg"):
            print(f"  {enc:4s}: {d[enc]:7.0f} frames/s  ({d[enc] / 120:.0f}x real time for 60 Hz stereo)"
                  + ("   goal >= 3,000 (default encoding)" if enc == "jpeg" else ""))
        print(f"  whole-frame search alone: {d['search_only_us']:.0f} us per frame")
    if "2" in only:
        print("2. accuracy against the truth:")
        accuracy(n)
    if "2b" in only:
        print("2b. support of the states, first impacts, same-sample ratios (probes and ordinary runs):")
        for seed in seeds:
            support_batch(40 if a.quick else 200, 10 if a.quick else 40, seed, a.side_oracle)
    if "3" in only:
        print("3. impacts:")
        impacts(max(n, 24))
    if "4" in only:
        print("4. relabel:")
        relabel(min(n, 20))
    if "5" in only:
        print("5. the stage:")
        stage(8 if a.quick else 32, 4 if a.quick else 8, 1 if a.quick else 3)


if __name__ == "__main__":
    main()
