"""The small HTML kit the reports share (``wiros demo``, ``wiros verify``, ``wiros iot-map``): escaping, a page with
title and CSS, headed sections, paragraphs, lists, tables from rows, and matplotlib figures as PNG files or embedded.

Text is escaped wherever it goes in; a fragment that is already HTML is marked :class:`Html` and passes through.
Every builder returns a string, so a report is a list of fragments handed to :func:`page`. matplotlib is imported
only by the figure helpers (Agg backend: files, no display).
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any, Iterable, Sequence

TABLE_CSS = "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}"


class Html(str):
    """A fragment that is already HTML: :func:`esc` (and so every builder here) leaves it unchanged."""


def esc(value: object) -> str:
    """``value`` as HTML text: ``str(value)`` escaped, or unchanged if it is :class:`Html`."""
    return value if isinstance(value, Html) else html.escape(str(value))


def _attrs(**attrs: object) -> str:
    """`` name="value"`` for each attribute that is not None (``cls`` is written ``class``)."""
    return "".join(f' {"class" if k == "cls" else k}="{esc(v)}"' for k, v in attrs.items() if v is not None)


def heading(text: object, level: int = 2, anchor: str | None = None) -> str:
    """``<hN id=anchor>text</hN>``."""
    return f"<h{level}{_attrs(id=anchor)}>{esc(text)}</h{level}>"


def section(title: object, body: Iterable[str], anchor: str | None = None, level: int = 2) -> str:
    """A heading followed by its body fragments."""
    return "\n".join([heading(title, level, anchor), *body])


def paragraph(text: object, cls: str | None = None) -> str:
    """``<p class=cls>text</p>``."""
    return f"<p{_attrs(cls=cls)}>{esc(text)}</p>"


def bullet_list(items: Iterable[object], cls: str | None = None) -> str:
    """``<ul>`` of the items, each ``<li class=cls>``."""
    return "<ul>" + "".join(f"<li{_attrs(cls=cls)}>{esc(i)}</li>" for i in items) + "</ul>"


def table(rows: Iterable[Sequence[object]], header: Sequence[object] | None = None, row_headers: bool = False) -> str:
    """A table of ``rows`` (cells are text, escaped), under a ``header`` row if given; ``row_headers``: the first
    cell of each row is a ``<th>``."""
    out = ["<table>"]
    if header is not None:
        out.append("<tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr>")
    for row in rows:
        cells = [f"<td>{esc(c)}</td>" for c in row]
        if row_headers and cells:
            cells[0] = f"<th>{esc(row[0])}</th>"
        out.append("<tr>" + "".join(cells) + "</tr>")
    return "".join(out) + "</table>"


def img(src: str, alt: str | None = None, style: str | None = None) -> str:
    """``<img>`` of ``src`` (a file name beside the page, or a ``data:`` URI from :func:`png_data_uri`)."""
    return f"<img{_attrs(src=src, alt=alt, style=style)}>"


def figure(src: str, caption: object, alt: str | None = None, style: str | None = None) -> str:
    """An image with a caption below it."""
    return f"<figure>{img(src, alt, style)}<figcaption>{esc(caption)}</figcaption></figure>"


def page(title: object, body: Iterable[str], css: str = "") -> str:
    """The whole document: UTF-8, ``title``, one ``<style>`` of ``css``, then the body fragments."""
    style = f"<style>{css}</style>" if css else ""
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{esc(title)}</title>{style}</head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")


def write_page(path: str | Path, title: object, body: Iterable[str], css: str = "") -> Path:
    """Write :func:`page` to ``path`` (UTF-8); returns the path."""
    path = Path(path)
    path.write_text(page(title, body, css), encoding="utf-8")
    return path


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (imported on first use: matplotlib is slow to import)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig: Any, dpi: float | None = None, bbox_inches: str | None = None, tight_layout: bool = False) -> bytes:
    """The PNG of a matplotlib figure (``dpi`` None: the figure's own), then closes the figure."""
    buf = io.BytesIO()
    try:
        if tight_layout:
            fig.tight_layout()
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches=bbox_inches)
    finally:
        pyplot().close(fig)
    return buf.getvalue()


def save_png(fig: Any, path: Path, dpi: float = 90, bbox_inches: str | None = None, tight_layout: bool = True) -> str:
    """Write a figure as ``path`` (PNG, tight layout by default), close it; returns the file name for :func:`img`."""
    path.write_bytes(png_bytes(fig, dpi, bbox_inches, tight_layout))
    return path.name


def png_data_uri(png: bytes) -> str:
    """A ``data:`` URI of PNG bytes: the image embedded in the page itself."""
    return "data:image/png;base64," + base64.b64encode(png).decode()


__all__ = ["TABLE_CSS", "Html", "bullet_list", "esc", "figure", "heading", "img", "page", "paragraph", "png_bytes",
           "png_data_uri", "pyplot", "save_png", "section", "table", "write_page"]
