"""The report's place task: with a cup in the workspace, the cup, the placed share, what
became of the tosses, the arcs from the toss into (or past) the cup, where the tosses came
down, time to placed and failures by cause. Left out (with a note) when no run has a cup."""

from __future__ import annotations

import pandas as pd

from .. import figures as F
from .. import taskfigures as TF
from .. import tables as T
from ..primitives import Section, fmt, kv_html, pct, table_html
from ..tables import place as P
from .context import ReportContext

MAX_ARCS = 30          # episodes drawn in the meridian figure: failures first, then placed
MAX_LANDINGS = 5000    # tossed episodes whose landing points are computed (the first, in run order)
BALL_COLUMNS = ["run_id", "episode", "t_ns", "x_m", "y_m", "z_m"]


def _ball(ctx: ReportContext, runs: list[str], keys: list[tuple[str, int]]) -> tuple[pd.DataFrame | None, str]:
    """The ball's positions of these episodes: the simulator's truth, else the online
    observer's valid estimates; and which it is."""
    if not keys:
        return None, ""
    truth = ctx.load("truth", runs, BALL_COLUMNS, keys)
    if truth is not None and len(truth):
        return truth, "the simulator's truth"
    obs = ctx.load("observer", runs, BALL_COLUMNS + ["valid"], keys)
    if obs is not None and len(obs):
        return obs[obs["valid"].astype(bool)][BALL_COLUMNS], "the online observer's valid estimates"
    return None, ""


def place_section(ctx: ReportContext) -> Section | None:
    """The section, None when no selected run has a cup in its workspace."""
    cups = P.run_cups(ctx.runs_df)
    if not len(cups):
        return None
    s = Section("place", "Place task (cup)")
    runs = sorted(cups["run_id"])
    ep = ctx.episodes[ctx.episodes["run_id"].isin(runs)]
    modes = ctx.load("modes", runs, ["run_id", "episode", "t_ns", "mode"])
    starts = P.toss_starts(modes)
    st = P.place_stats(ep, starts)
    geo = cups.drop(columns="run_id").drop_duplicates()
    c0 = geo.iloc[0]
    ctx.summary["place"] = {"runs": len(runs), "cups": geo.to_dict("records"), **st.to_dict()}
    lo, hi = st.placed_interval
    tlo, thi = st.tossed_interval
    ttp = st.time_to_placed
    s.blocks.append(kv_html([
        ("runs with a cup", f"{len(runs)} of {len(ctx.runs_df)}"),
        ("the cup" + ("s" if len(geo) > 1 else ""), "; ".join(
            f"floor centre ({fmt(g.x_m, 3)}, {fmt(g.y_m, 3)}, {fmt(g.z_floor_m, 3)}) m, inner radius "
            f"{fmt(g.inner_radius_m, 3)} m, rim {fmt(g.rim_height_m, 3)} m high, wall {fmt(g.wall_m, 3)} m"
            for g in geo.itertuples())),
        ("placed (the task's success)", f"{st.placed} of {st.episodes}: {pct(st.placed / st.episodes if st.episodes else float('nan'))} "
                                        f"(95 % Wilson interval {pct(lo)} – {pct(hi)})"),
        ("episodes that tossed", f"{st.tossed}; placed after a toss {st.placed_after_toss} "
                                 f"({pct(st.placed_after_toss / st.tossed if st.tossed else float('nan'))}, "
                                 f"95 % {pct(tlo)} – {pct(thi)})"),
        ("time to placed (from the throw)", f"median {fmt(ttp['median_s'], 2)} s, quartiles {fmt(ttp['q25_s'], 2)} – "
                                            f"{fmt(ttp['q75_s'], 2)} s over {ttp['n']} placed episodes"),
        ("carry (first place to first toss)", f"median {fmt(st.carry_s['median_s'], 2)} s, quartiles "
                                              f"{fmt(st.carry_s['q25_s'], 2)} – {fmt(st.carry_s['q75_s'], 2)} s"),
    ]))
    fails = T.failures_by_cause(ctx.runs_df[ctx.runs_df["run_id"].isin(runs)], ep)
    ctx.summary["place"]["failures_by_cause"] = fails.to_dict("records")
    s.blocks.append("<h3>Failures by cause</h3><p>Episodes of the runs with a cup that did not end placed.</p>"
                    + table_html(fails, formats={"share": pct}))
    keys = list(zip(starts["run_id"].astype(str), starts["episode"].astype(int)))[:MAX_LANDINGS]
    ball, what = _ball(ctx, runs, keys)
    if ball is None:
        s.note = "No ball positions (truth or observer) for the tossed episodes: the arcs are left out."
        return s
    landing = P.landing_points(ball, starts, cups, ep)
    summ = P.landing_summary(landing, cups)
    ctx.summary["place"]["landing"] = summ.to_dict("records")
    s.blocks.append("<h3>Where the tosses came down</h3><p>The point where the ball first came down through the "
                    f"plane of the rim's top after its first toss ({what}), by the episode's outcome; "
                    "within_radius: the share that came down inside the inner radius.</p>"
                    + table_html(summ, formats={"within_radius": pct}))
    outcome = {(str(r), int(e)): str(o) for r, e, o in zip(ep["run_id"], ep["episode"], ep["outcome"])}
    order = sorted(keys, key=lambda k: (outcome.get(k) == "placed", k))[:MAX_ARCS]
    arcs = P.meridian_arcs(ball[ball.set_index(["run_id", "episode"]).index.isin(order)], starts, cups)
    s.blocks.append(ctx.figure("Toss arcs in the cup's meridian plane", TF.cup_arcs(
        arcs, outcome, float(c0.inner_radius_m), float(c0.rim_height_m), float(c0.wall_m)),
        f"The ball ({what}) from its first toss to the end of the episode, drawn as distance from the cup's axis "
        f"against height above the cup's floor (exact for the cup, a solid of revolution); {len(arcs)} of "
        f"{len(keys)} tossed episodes, failures first. Shaded: the cup's wall and floor"
        + (" (of the first cup; the runs have more than one)." if len(geo) > 1 else "."), 420))
    s.blocks.append(ctx.figure("Landing points", TF.landing_scatter(landing, float(c0.inner_radius_m)),
                               "Top view: where each toss came down through the rim's plane, relative to the cup's "
                               "axis, coloured by the episode's outcome; the circle is the inner radius.", 420))
    s.blocks.append(ctx.figure("Time to placed", F.histogram_bar(st.time_to_placed_hist, "time to placed (s)",
                                                                   unit="s"),
                               f"Time from the throw to the ball at rest in the cup, {ttp['n']} placed episodes.", 300))
    return s


__all__ = ["place_section"]
