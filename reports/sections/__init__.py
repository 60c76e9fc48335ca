"""The sections of the HTML report, one module each, in page order: overview, place task
(with a cup), episode traces, mode switches with the relabel audit, estimation error,
threshold fits, comparison of deployments, deployment search (the page adds "about").
Each takes the ``ReportContext`` (what every section reads) and returns a ``reports.primitives.Section``; a section
whose tables are missing is kept with a note saying what is missing and which stage
makes it."""

from .compare import compare_section
from .context import ReportContext
from .errors import errors_section
from .fits import fits_section, prepares_block
from .overview import overview_section
from .place import place_section
from .search import search_section
from .switches import switch_section
from .traces import choose_trace_episodes, traces_section

__all__ = ["ReportContext", "choose_trace_episodes", "compare_section", "errors_section", "fits_section",
           "overview_section", "place_section", "prepares_block", "search_section", "switch_section", "traces_section"]
