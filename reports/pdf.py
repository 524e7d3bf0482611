"""The report as PDF: the same HTML document printed by WeasyPrint (A4, print CSS).

WeasyPrint is pure Python but needs the system Pango library (Debian packages
``libpango-1.0-0`` and ``libpangoft2-1.0-0``) and at least one font (``fonts-dejavu-core``).
The document carries its own print rules (:data:`reports.html.CSS`): A4 pages, every
section on a new page, figures and tables never split.
"""

from __future__ import annotations

import contextlib
import logging
from types import ModuleType
from typing import Any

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


class PdfJob:
    """One PDF rendering in a process forked at construction, fed the document later.

    WeasyPrint's import (about a second) and the rendering then run beside the caller's
    work: the report builder starts the job before it reads the study, hands over the
    document as soon as its PNG figures are in (:meth:`submit`) and collects the PDF after
    the HTML's SVG figures (:meth:`result`). Where processes cannot be forked the document
    is rendered in :meth:`result`. Use as a context manager: leaving it ends the process.
    """

    def __init__(self) -> None:
        from suspension_study.study.infra import forking

        self._document: str | None = None
        self._child = forking.Child(_serve) if forking.can_fork() else None

    def submit(self, document: str) -> None:
        """Hand over the complete, self-contained HTML document to print."""
        if self._child is None:
            self._document = document
        else:
            self._child.conn.send_bytes(document.encode("utf-8"))

    def result(self) -> bytes:
        """The PDF bytes of the submitted document.

        Raises
        ------
        PdfUnavailable
            WeasyPrint or Pango cannot be loaded.
        RuntimeError
            WeasyPrint failed, or its process ended without an answer.
        """
        if self._child is None:
            if self._document is None:
                raise RuntimeError("no document was submitted")
            return render_pdf(self._document)
        kind, value = self._child.recv("PDF")
        if kind == "unavailable":
            raise PdfUnavailable(value)
        if kind == "error":
            raise RuntimeError(value)
        return value

    def close(self) -> None:
        """End the process (at once if it is still rendering)."""
        if self._child is not None:
            self._child.close()

    def __enter__(self) -> PdfJob:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _serve(conn: Any) -> None:
    """The PDF process: import WeasyPrint, wait for the document, answer (kind, value)."""
    with contextlib.suppress(PdfUnavailable):
        _weasyprint()  # now, while the parent reads the study and draws
    try:
        document = conn.recv_bytes().decode("utf-8")
    except EOFError:
        return
    try:
        answer = ("ok", render_pdf(document))
    except PdfUnavailable as exc:
        answer = ("unavailable", str(exc))
    except Exception as exc:  # reported by the parent, with the type
        answer = ("error", f"{type(exc).__name__}: {exc}")
    with contextlib.suppress(OSError):
        conn.send(answer)
