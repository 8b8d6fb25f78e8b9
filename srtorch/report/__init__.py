"""Self-contained HTML reports of a pipeline result (``srtorch enhance --report DIR``).

Front door: :func:`write_report` writes ``DIR/report.html`` with the figures the
result has data for (input thumbnails, registration overlays, CRF / IMF curves,
certainty maps, cost-vs-iteration, before/after crops), every figure a
matplotlib PNG embedded as base64 so the page is one file. matplotlib is
imported only when a report is written (Agg canvas, no pyplot, no global state).
"""

from srtorch.report.html import REPORT_SECTIONS, build_report_html, write_report

__all__ = ["REPORT_SECTIONS", "build_report_html", "write_report"]
