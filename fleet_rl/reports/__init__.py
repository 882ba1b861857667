"""Reports: statistics, the claims reports, the figures and the merging of runs.

* :mod:`~fleet_rl.reports.stats`: the one statistics module (paired tests, intervals, Holm's
  correction, detectable differences, formatting) that every report uses;
* :mod:`~fleet_rl.reports.collect`: merge a sweep's runs into collected CSVs;
* :mod:`~fleet_rl.reports.plots`: the paper's figures and their summary;
* :mod:`~fleet_rl.reports.claims`: the paper's claims, judged on the runs (``claims.md``);
* :mod:`~fleet_rl.reports.fleet_report`: the fleet experiment's claims (``fleet_claims.md``).
"""

from fleet_rl.reports.claims import claims_report
from fleet_rl.reports.collect import collect
from fleet_rl.reports.fleet_report import fleet_report
from fleet_rl.reports.plots import make_figures

__all__ = ["claims_report", "collect", "fleet_report", "make_figures"]
