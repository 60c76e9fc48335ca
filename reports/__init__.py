"""Reports: statistics tables (tables.py), plotly figure specs (figures.py), the static HTML
report (html.py, assets/), the Rerun export of one run (rerun_export.py), and where they read
from (source.py: a dataset, or recordings read directly by recording.py)."""
