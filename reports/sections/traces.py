"""The report's episode traces: a few episodes drawn in full (ball height against time
with the controller's mode beneath, as in the paper's Figure 1), chosen by rule and
captioned with the reason, and the table of every episode (capped)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ingest.tables import run_kinds
from pipeline.support import supported_mask

from .. import figures as F
from .. import tables as T
from ..primitives import Figure, Section, decimate, esc, table_html
from .context import ReportContext

TRACE_COLUMNS = {
    "observer": ["run_id", "episode", "t_ns", "x_m", "y_m", "z_m", "valid"],
    "truth": ["run_id", "episode", "t_ns", "x_m", "y_m", "z_m"],
    "states": ["run_id", "episode", "t_ns", "z_m"],  # and "support" when the table has it
    "modes": ["run_id", "episode", "t_ns", "mode"],
    "impacts": ["run_id", "episode", "t_ns"],
    "truth_impacts": ["run_id", "episode", "t_ns", "z_m", "kind"],
    "impacts_reestimated": ["run_id", "episode", "t_ns", "z_m", "rejected"],
}
"""The columns a trace reads from each table."""


def choose_trace_episodes(episodes: pd.DataFrame, spurious: pd.DataFrame | None, k: int
                          ) -> list[tuple[str, int, str]]:
    """Up to k (run_id, episode, why) to draw in full: the most spurious switches, the most
    online switches, the first of each failure outcome, the slowest and a median success,
    then the first episodes."""
    chosen: list[tuple[str, int, str]] = []
    seen: set[tuple[str, int]] = set()

    def add(row, why: str) -> None:
        key = (str(row["run_id"]), int(row["episode"]))
        if key not in seen and len(chosen) < k:
            seen.add(key)
            chosen.append((key[0], key[1], why))

    if not len(episodes):
        return chosen
    ep = episodes.sort_values(["run_id", "episode"], kind="stable").reset_index(drop=True)
    if spurious is not None and len(spurious):
        sp = spurious[spurious["spurious_switches"] > 0].sort_values(
            ["spurious_switches", "run_id", "episode"], ascending=[False, True, True], kind="stable")
        for _, r in sp.head(2).iterrows():
            add(r, f"{int(r['spurious_switches'])} spurious switch(es) (most in the data)")
    if "n_switches" in ep and ep["n_switches"].notna().any():
        r = ep.loc[ep["n_switches"].astype(float).idxmax()]
        add(r, f"most online switches ({int(r['n_switches'])})")
    out = ep["outcome"].astype(str)
    for o in [o for o in T.outcome_order(out.unique()) if not T.task_done([o])[0]]:
        if (out == o).any():
            add(ep[out == o].iloc[0], f"first episode with outcome {o}")
    succ = ep[T.task_done(out)]
    if len(succ):
        ttr = succ["time_to_rest_s"].astype(float)
        if ttr.notna().any():
            add(succ.loc[ttr.idxmax()], f"slowest success (time to rest {ttr.max():.2f} s)")
            med = ttr.median()
            add(succ.loc[(ttr - med).abs().idxmin()], f"median success (time to rest near {med:.2f} s)")
    for _, r in ep.iterrows():
        if len(chosen) >= k:
            break
        add(r, "first episodes")
    return chosen


def traces_section(ctx: ReportContext, max_traces: int, max_rows: int
                   ) -> tuple[Section, list[tuple[str, int, str]]]:
    """The section and the (run_id, episode, why) of the episodes drawn in full."""
    s = Section("traces", "Episode traces")
    src, run_ids, ep = ctx.source, ctx.runs, ctx.episodes
    spurious = ctx.audit.spurious_per_episode if ctx.audit is not None else None
    runs_df = src.table("runs", runs=run_ids) if run_ids is not None else src.table("runs")
    primary, what = T.primary_runs(runs_df)
    chosen = choose_trace_episodes(ep[ep["run_id"].isin(primary)], spurious, max_traces)
    s.blocks.append(
        f"<p>Ball height against time with the controller's mode beneath, as in the paper's Figure 1, for "
        f"{len(chosen)} of {len(ep):,} episodes chosen by rule among the {esc(what)} (the reason is in each "
        f"caption); the other episodes are summarised in the table below and in the statistics of the other "
        f"sections.</p>")
    keys = [(r, e) for r, e, _ in chosen]
    rsel = sorted({r for r, _ in keys})
    want = dict(TRACE_COLUMNS)
    if src.has("states") and "support" in src.columns("states"):
        want["states"] = want["states"] + ["support"]
    data = {n: ctx.load(n, rsel, cols, keys) if keys else None for n, cols in want.items()}
    data["relabel"] = src.table("relabel", runs=rsel, episodes=keys) if src.has("relabel") and keys else None
    ctx_boxes = T.workspace_boxes(runs_df)
    epi = ep.set_index(["run_id", "episode"])
    for run_id, episode, why in chosen:
        key = (run_id, episode)
        boxes = ctx_boxes[ctx_boxes["run_id"] == run_id]
        s.blocks.append(_episode_figure(ctx, data, epi.loc[key] if key in epi.index else None, key, why, boxes))
    ctx.summary["traced_episodes"] = [{"run_id": r, "episode": e, "why": w} for r, e, w in chosen]
    extra = None
    if spurious is not None:
        extra = spurious[["run_id", "episode", "spurious_switches"]]
    tab, total = T.episode_table(ep.assign(kind=ep["run_id"].map(run_kinds(runs_df))), extra, max_rows)
    s.blocks.append("<h3>All episodes</h3>")
    s.blocks.append('<p><label>Filter rows: <input id="episode-filter" type="search" '
                    'placeholder="run id, outcome, ..." autocomplete="off"></label></p>')
    s.blocks.append('<div class="scroll tall">' + table_html(tab, table_id="episode-table") + "</div>")
    if total > len(tab):
        msg = (f"The table lists {len(tab):,} of {total:,} episodes (ordinary runs before probes, failures "
               "first, then in run order); the dataset holds them all.")
        s.blocks.append(f'<p class="note">{esc(msg)}</p>')
        ctx.notes.append(msg)
    return s, chosen


def _rows(df: pd.DataFrame | None, key: tuple[str, int]) -> pd.DataFrame | None:
    """The rows of one (run_id, episode) in time order, None when there are none."""
    if df is None or not len(df):
        return None
    m = df[(df["run_id"] == key[0]) & (df["episode"] == key[1])]
    return m.sort_values("t_ns") if len(m) else None


def _secs(df: pd.DataFrame) -> np.ndarray:
    return df["t_ns"].to_numpy(np.int64) / 1e9


def _lines(data: dict[str, pd.DataFrame | None], key: tuple[str, int]
           ) -> tuple[dict[str, tuple], dict[str, tuple]]:
    """The height lines (observer, truth, re-estimate; invalid and extrapolated samples as
    gaps) and the mode lines (online, relabelled) of one episode, decimated."""
    z_lines, m_lines = {}, {}
    o = _rows(data["observer"], key)
    if o is not None:
        zz = o["z_m"].to_numpy(float).copy()
        if "valid" in o:
            zz[~o["valid"].to_numpy(bool)] = np.nan
        z_lines["observer (online)"] = decimate(_secs(o), zz)
    tr = _rows(data["truth"], key)
    if tr is not None:
        z_lines["truth"] = decimate(_secs(tr), tr["z_m"].to_numpy(float))
    st = _rows(data["states"], key)
    if st is not None:
        zz = st["z_m"].to_numpy(float).copy()
        if "support" in st:
            zz[~supported_mask(st)] = np.nan  # extrapolated states are not drawn
        z_lines["re-estimated"] = decimate(_secs(st), zz)
    md = _rows(data["modes"], key)
    if md is not None:
        m_lines["online mode"] = decimate(_secs(md), md["mode"].to_numpy(float), max_points=5000)
    rl = _rows(data["relabel"], key)
    if rl is not None:
        col = T.pick(rl, T.RELABEL_COLS)
        if col:
            mm = rl[col].to_numpy(float)
            mm[mm < 0] = np.nan  # no re-estimated state
            m_lines["relabelled mode"] = decimate(_secs(rl), mm, max_points=5000)
    return z_lines, m_lines


def _marks(data: dict[str, pd.DataFrame | None], key: tuple[str, int]) -> dict[str, tuple]:
    """The impact markers of one episode: microphone, true (impacts on the blade) and
    re-estimated (not rejected)."""
    marks = {}
    im = _rows(data["impacts"], key)
    if im is not None:
        marks["microphone impacts"] = (_secs(im), None)
    ti = _rows(data["truth_impacts"], key)
    if ti is not None:
        ti = ti[ti["kind"].astype(int) == 0] if "kind" in ti else ti
        marks["true impacts"] = (_secs(ti), ti["z_m"].to_numpy(float))
    ri = _rows(data["impacts_reestimated"], key)
    if ri is not None:
        if "rejected" in ri:
            ri = ri[~ri["rejected"].astype(bool)]
        marks["re-estimated impacts"] = (_secs(ri), ri["z_m"].to_numpy(float) if "z_m" in ri else None)
    return marks


def _bands(data: dict[str, pd.DataFrame | None], key: tuple[str, int], boxes: pd.DataFrame) -> list[tuple]:
    """The obstacles' height ranges while the ball (truth, else the observer's valid
    estimates) is over their footprint (inflated by the ball radius, 2 cm)."""
    if not len(boxes):
        return []
    src = _rows(data["truth"], key)
    if src is None:
        src = _rows(data["observer"], key)
        if src is not None and "valid" in src:
            src = src[src["valid"].to_numpy(bool)]
    if src is None or not len(src):
        return []
    return T.obstacle_spans(_secs(src), src["x_m"].to_numpy(float), src["y_m"].to_numpy(float), boxes, 0.02)


def _episode_figure(ctx: ReportContext, data: dict[str, pd.DataFrame | None], e: pd.Series | None,
                    key: tuple[str, int], why: str, boxes: pd.DataFrame) -> Figure:
    run_id, episode = key
    t0 = float(e["start_t_ns"]) / 1e9 if e is not None and pd.notna(e["start_t_ns"]) else 0.0
    z_lines, m_lines = _lines(data, key)
    marks = _marks(data, key)
    bands = _bands(data, key, boxes)
    outcome = str(e["outcome"]) if e is not None else "?"
    ttr = float(e["time_to_rest_s"]) if e is not None and pd.notna(e["time_to_rest_s"]) else math.nan
    have = ", ".join(list(z_lines) + list(m_lines) + list(marks)) or "no samples"
    cap = (f"Run {run_id}, episode {episode} ({why}); outcome {outcome}"
           + (f", time to rest {ttr:.2f} s" if math.isfinite(ttr) else "")
           + f". Top: ball height z of the ball centre; bottom: controller mode. Shown: {have}. "
           "Impact markers of the microphone sit on the panel's floor. "
           + ("Shaded: the height range of each workspace obstacle while the ball (truth, else the observer) is "
              "over its footprint (within the ball radius): the ball clears it when its height is outside the band "
              f"({', '.join(sorted({b[0] for b in bands}))}). " if bands else "")
           + "Zoom with the mouse; double-click to reset.")
    return ctx.figure(f"Episode {episode} of run {run_id}", F.episode_trace(z_lines, m_lines, marks, t0, bands), cap,
                      440)


__all__ = ["TRACE_COLUMNS", "choose_trace_episodes", "traces_section"]
