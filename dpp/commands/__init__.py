"""The subcommands of ``dpp``, one module per group: each module's ``add_NAME(sub)`` adds
the subcommand's parser (its flags, its line in ``dpp --help``, the function it runs), and
``cmd_NAME(args)`` calls one function of ingest/ or reports/ and prints where the outputs
went; its docstring is the description ``dpp NAME --help`` prints.

  simulate.py  simulate, evaluate     fit.py      fit
  data.py      info, ingest, compact, export ros2
  stages.py    estimate, relabel      report.py   report, view
  warmup.py    warmup         deploy.py   deploy
"""

from . import data, deploy, fit, report, simulate, stages, warmup

ADDERS = (simulate.add_simulate, simulate.add_evaluate, fit.add_fit, data.add_info, data.add_ingest,
          data.add_compact, report.add_report, report.add_view, stages.add_estimate, stages.add_relabel,
          data.add_export, deploy.add_deploy, warmup.add_warmup)
"""The subcommands in the order ``dpp --help`` lists them."""

__all__ = ["ADDERS"]
