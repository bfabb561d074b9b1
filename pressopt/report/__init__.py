"""The study report: one self-contained HTML page (plotly.js embedded, nothing fetched).

>>> from pressopt.report import ReportContext, write_report   # doctest: +SKIP
>>> write_report("reports/paper", ReportContext(study_name="paper", ...))  # doctest: +SKIP
PosixPath('reports/paper/report.html')

``figures`` builds the plotly figures (report units, converted from SI once),
``html`` the page, ``paper`` the source study's figures beside the computed ones.
"""

from __future__ import annotations

from .html import ReportContext, render, write_report
from .paper import paper_figures

__all__ = ["ReportContext", "write_report", "render", "paper_figures"]
