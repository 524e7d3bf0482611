"""The study report as one self-contained HTML document (figures inline as SVG).

:func:`build_html` turns a :class:`reports.loader.Study` (results read from files) and a
:class:`ReportContext` (plain facts about the model: units, parameter sets, controller
structure, passed in by the caller) into an HTML string with nine sections. The same
document is printed to PDF by :mod:`reports.pdf`; its CSS (``report.css``) has screen and
print rules (A4, figures and tables never split across pages). No JavaScript, no external
resources.

Every sentence about results is generated from the numbers in the files. One module per
section (:mod:`.summary`, :mod:`.setup_section`, :mod:`.force`, :mod:`.responses`,
:mod:`.optimisation`, :mod:`.linear`, :mod:`.montecarlo`, :mod:`.sensors_power`,
:mod:`.reproducibility`), the
shared pieces in :mod:`.common` and the document frame in :mod:`.document`.
"""

from suspension_study.reports.html.common import CSS, SECTIONS, Missing, ReportContext
from suspension_study.reports.html.document import build_html

__all__ = ["CSS", "SECTIONS", "Missing", "ReportContext", "build_html"]
