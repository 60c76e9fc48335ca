"""The accounting of one extraction: what was kept per topic and per episode.

``Tally`` counts the messages and samples accepted per topic, the log-time range, time
going backwards on a topic, non-finite states, messages outside the contract, the
episode markers (``EpisodeMarks``) and the per-episode counters that become the
``episodes`` table's n_* columns. The extractors feed it as they accept rows; the
reconciliation (``ingest.reconcile``) and the episodes table (``episodes_table``) read it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import numpy as np
import pyarrow as pa

from ingest import tables as tb
from ingest.recording import channels as ch

# per-episode counters (slots of Tally.ep_counts)
C_OBSERVER, C_TRUTH, C_MODES, C_SWITCHES, C_JOINTS, C_MIC, C_TRUTH_IMPACTS, C_POKES, C_FRAMES_LEFT, C_FRAMES_RIGHT = \
    range(10)
N_COUNTS = 10
COUNT_COLUMNS = (("n_observer", C_OBSERVER), ("n_modes", C_MODES), ("n_switches", C_SWITCHES),
                 ("n_joints", C_JOINTS), ("n_mic_impacts", C_MIC), ("n_truth_impacts", C_TRUTH_IMPACTS),
                 ("n_pokes", C_POKES), ("n_frames_left", C_FRAMES_LEFT), ("n_frames_right", C_FRAMES_RIGHT))
"""The episodes table's counter columns and their slots (the truth count is not a column)."""

INIT_COLUMNS = ("x0_m", "y0_m", "z0_m", "vx0_mps", "vy0_mps", "vz0_mps")


@dataclasses.dataclass
class EpisodeMarks:
    """What an episode's start and end markers say (times in ns since the recording start;
    None: that marker was not read)."""

    number: int
    start: int | None = None
    end: int | None = None
    outcome: int | None = None  # ingest.recording.channels.OUTCOME_NAMES code
    ttr: float = math.nan  # time to rest, s
    seed: int | None = None
    init: tuple = (math.nan,) * 6  # the ball's initial state (m, m/s)


class Tally:
    """Counts of one extraction (see the module docstring)."""

    def __init__(self) -> None:
        self.msg_count: dict[str, int] = {}  # topic -> messages accepted
        self.samples: dict[str, int] = {}  # topic -> samples (rows) accepted
        self.t0: int | None = None  # log time of the first message (recording start), ns
        self.t_min: int | None = None
        self.t_max: int | None = None
        self.last_t: dict[str, int] = {}
        self.backwards: dict[str, list] = {}  # topic -> [count, first (t_prev, t) pair]
        self.nonfinite: dict[str, int] = {}  # topic -> samples with NaN/inf state values
        self.other: dict[str, int] = {}  # topics outside the contract -> messages
        self.current_episode = -1  # the episode open at the last accepted marker
        self.episodes: dict[int, EpisodeMarks] = {}
        self.ep_counts: dict[int, np.ndarray] = {}

    def time(self, t: int) -> None:
        """Widen the log-time range by ``t`` (the first time is the recording start)."""
        if self.t0 is None:
            self.t0 = self.t_min = self.t_max = t
        elif t < self.t_min:
            self.t_min = t
        elif t > self.t_max:
            self.t_max = t

    def accepted(self, topic: str, messages: int, samples: int) -> None:
        self.msg_count[topic] = self.msg_count.get(topic, 0) + messages
        self.samples[topic] = self.samples.get(topic, 0) + samples

    def check_order(self, topic: str, t: np.ndarray | int) -> None:
        """Count the times of ``topic`` (one, or an array in arrival order) that go back
        before the one read before them; the first such pair is kept for the warning."""
        if isinstance(t, np.ndarray):
            if t.size == 0:
                return
            first, last = int(t[0]), int(t[-1])
            inner = int(np.count_nonzero(t[1:] < t[:-1])) if t.size > 1 else 0
        else:
            first = last = t
            inner = 0
        prev = self.last_t.get(topic)
        back = inner + (1 if prev is not None and first < prev else 0)
        if back:
            entry = self.backwards.setdefault(topic, [0, None])
            if entry[1] is None:
                if prev is not None and first < prev:
                    entry[1] = (prev, first)
                else:
                    i = int(np.argmax(t[1:] < t[:-1]))
                    entry[1] = (int(t[i]), int(t[i + 1]))
            entry[0] += back
        self.last_t[topic] = max(last, prev) if prev is not None else last

    def count(self, e: int, slot: int, n: int) -> None:
        """Add ``n`` to counter ``slot`` of episode ``e``."""
        c = self.ep_counts.get(e)
        if c is None:
            c = self.ep_counts[e] = np.zeros(N_COUNTS, np.int64)
        c[slot] += n

    def marker(self, e: int, t: int, s: Mapping) -> None:
        """Apply an episode marker (the scalars of a dpp.EpisodeMarker) at time ``t``."""
        ep = self.episodes.get(e)
        if ep is None:
            ep = self.episodes[e] = EpisodeMarks(e)
        if s["kind"] == ch.EPISODE_MARKER_START:
            ep.start = t
            ep.seed = int(s["seed"])
            ep.init = (s["x_m"], s["y_m"], s["z_m"], s["vx_mps"], s["vy_mps"], s["vz_mps"])
            self.current_episode = e
        elif s["kind"] == ch.EPISODE_MARKER_END:
            ep.end = t
            ep.outcome = int(s["outcome"])
            ep.ttr = float(s["time_to_rest_s"])
            if self.current_episode == e:
                self.current_episode = -1

    def counts_of(self, e: int) -> dict[str, int]:
        """The counter columns of episode ``e``."""
        c = self.ep_counts.get(e, np.zeros(N_COUNTS, np.int64))
        return {name: int(c[slot]) for name, slot in COUNT_COLUMNS}


def outcome_name(code: int) -> str:
    """The name of an outcome code (``unknown(<code>)`` past the known ones)."""
    return ch.OUTCOME_NAMES[code] if code < len(ch.OUTCOME_NAMES) else f"unknown({code})"


def episodes_table(run_id: str, episodes: Sequence[EpisodeMarks], counts: Sequence[Mapping[str, int]]) -> pa.Table:
    """The ``episodes`` rows of one run, one per ``episodes`` item in that order, with
    ``counts[i]`` the counter columns of episode i."""
    rows: dict[str, list] = {name: [] for name in tb.columns("episodes")}
    for ep, c in zip(episodes, counts):
        start, end, code = ep.start, ep.end, ep.outcome
        rows["episode"].append(ep.number)
        rows["seed"].append(ep.seed)
        rows["start_t_ns"].append(start)
        rows["end_t_ns"].append(end)
        rows["duration_s"].append((end - start) / 1e9 if start is not None and end is not None else math.nan)
        rows["outcome"].append(None if code is None else outcome_name(code))
        rows["outcome_code"].append(None if code is None else min(code, 127))
        rows["time_to_rest_s"].append(ep.ttr)
        rows["complete"].append(start is not None and end is not None)
        for name, v in zip(INIT_COLUMNS, ep.init):
            rows[name].append(v)
        for name, _slot in COUNT_COLUMNS:
            rows[name].append(c[name])
    rows["run_id"] = [run_id] * len(rows["episode"])
    return pa.Table.from_pydict(rows, schema=tb.schema("episodes"))


__all__ = ["COUNT_COLUMNS", "EpisodeMarks", "Tally", "episodes_table", "outcome_name"]
