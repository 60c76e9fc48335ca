"""Reports: statistics tables (tables.py), plotly figure specs (figures.py), the static HTML
report (html.py: the page; primitives.py: escaping, formatting, the figure and section
records; sections/: one module per section, assets/), the Rerun export of one run
(rerun_export.py), and where they read from (source.py: a dataset, or recordings ingested
into a temporary dataset)."""
