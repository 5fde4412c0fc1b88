"""A static HTML report of a converted library (a batch output folder): ``build_report``.

collect (ledger + manifests -> index), thumbnails (renders, cached beside each asset), html
(the page and its one index), build (the three together), cli (``plantbake report``).
"""
from jobs.report.build import build_report

__all__ = ["build_report"]
