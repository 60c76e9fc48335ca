"""What every section of the report reads: the source, the selected runs and episodes,
the figure numbering, and the two things sections write besides their blocks (the
``summary`` that becomes summary.json, and the report's notes)."""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import pandas as pd

from ..primitives import FigureNumbers
from ..source import Source
from ..tables import RelabelAudit


@dataclasses.dataclass
class ReportContext:
    source: Source
    runs: list[str] | None  # the run ids selected with --runs (None: every run)
    runs_df: pd.DataFrame  # the runs table of the selected runs
    episodes: pd.DataFrame  # the episodes table of the selected runs
    figure: FigureNumbers
    summary: dict[str, Any]  # the headline numbers, written as summary.json
    notes: list[str]  # notes of the report (printed by dpp report)
    audit: RelabelAudit | None = None  # the relabel audit, when the relabel table is there
    audit_note: str = ""  # why there is no audit

    def load(self, name: str, runs: Sequence[str] | None, columns: Sequence[str] | None = None,
             episodes: Sequence[tuple[str, int]] | None = None) -> pd.DataFrame | None:
        """The table ``name`` of these runs (and episodes), None when the source has none."""
        if not self.source.has(name):
            return None
        return self.source.table(name, runs=runs, episodes=episodes, columns=columns)


__all__ = ["ReportContext"]
