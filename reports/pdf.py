"""The report as PDF: the same HTML document printed by WeasyPrint (A4, print CSS).

WeasyPrint is pure Python but needs the system Pango library (Debian packages
``libpango-1.0-0`` and ``libpangoft2-1.0-0``) and at least one font (``fonts-dejavu-core``).
The document carries its own print rules (:data:`reports.html.CSS`): A4 pages, every
section on a new page, figures and tables never split.
"""

from __future__ import annotations

import logging
from types import ModuleType

#: Debian packages WeasyPrint needs besides the Python wheel.
SYSTEM_PACKAGES: tuple[str, ...] = ("libpango-1.0-0", "libpangoft2-1.0-0", "fonts-dejavu-core")


class PdfUnavailable(RuntimeError):
    """WeasyPrint (or the Pango library under it) cannot be loaded."""


def _weasyprint() -> ModuleType:
    try:
        import weasyprint
    except ImportError as exc:
        raise PdfUnavailable("WeasyPrint is not installed (pip install weasyprint)") from exc
    except OSError as exc:  # Pango or its friends missing
        raise PdfUnavailable(
            f"WeasyPrint cannot load its system libraries ({exc}); install the Debian packages "
            + " ".join(SYSTEM_PACKAGES)
        ) from exc
    return weasyprint


def pdf_available() -> tuple[bool, str]:
    """Whether PDF rendering works here, and why not.

    Returns
    -------
    (bool, str)
        ``(True, version)`` or ``(False, reason)``.
    """
    try:
        wp = _weasyprint()
    except PdfUnavailable as exc:
        return False, str(exc)
    return True, str(getattr(wp, "__version__", "unknown"))


def render_pdf(document: str) -> bytes:
    """Print an HTML document to PDF bytes.

    Parameters
    ----------
    document : str
        A complete, self-contained HTML document (no external resources are fetched:
        everything it shows is inline).

    Returns
    -------
    bytes
        The PDF file's content.

    Raises
    ------
    PdfUnavailable
        WeasyPrint or Pango cannot be loaded.
    """
    wp = _weasyprint()
    log = logging.getLogger("weasyprint")
    level = log.level
    log.setLevel(logging.ERROR)  # unsupported screen-only CSS is expected; not news
    try:
        return wp.HTML(string=document, base_url=".").write_pdf()
    finally:
        log.setLevel(level)
