"""The report as a document: sections of paragraphs, tables, figure galleries and preformatted
text, built once and rendered to a self-contained HTML page and to Markdown.

A table cell may carry a CSS class (`Cell("MISSED", css="missed")`): how a cell is marked is
part of the document, not patched into the rendered HTML.
"""
from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from typing import Sequence, Union

HTML_STYLE = """
body{font-family:sans-serif;margin:1.5em;max-width:1400px}
table{border-collapse:collapse;margin:0.5em 0 1.5em 0;font-size:12px}
th,td{border:1px solid #ccc;padding:3px 6px;text-align:left}
th{background:#eee} .met{color:#060} .missed{color:#a00;font-weight:bold}
img{margin:4px;border:1px solid #ddd} figure{display:inline-block;margin:4px}
figcaption{font-size:12px}
"""


@dataclass(frozen=True)
class Figure:
    title: str
    file: str  #: relative to the run directory
    data: bytes
    mime: str


@dataclass(frozen=True)
class Cell:
    """A table cell; `css` is its HTML class (Markdown shows the text only)."""

    text: str
    css: str | None = None


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Table:
    header: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]

    @classmethod
    def of(cls, header: Sequence[str], rows: Sequence[Sequence[object]]) -> "Table":
        """A table from plain values (str() of each; a Cell stays as it is)."""
        return cls(tuple(header), tuple(tuple(c if isinstance(c, Cell) else Cell(str(c)) for c in row) for row in rows))


@dataclass(frozen=True)
class Gallery:
    """Figures side by side. `legend` explains the images' colours (HTML, where they are drawn);
    with `captions`, Markdown repeats each title under its image."""

    figures: tuple[Figure, ...]
    legend: str | None = None
    captions: bool = False


@dataclass(frozen=True)
class Preformatted:
    text: str
    language: str = ""


Block = Union[Paragraph, Table, Gallery, Preformatted]


@dataclass(frozen=True)
class Section:
    title: str
    blocks: tuple[Block, ...]


# ----------------------------------------------------------------------------------- HTML


def _html_cell(cell: Cell) -> str:
    css = f' class="{cell.css}"' if cell.css else ""
    return f"<td{css}>{html.escape(cell.text)}</td>"


def _html_figure(fig: Figure) -> str:
    """A figure embedded in the page as base64, with its title as alt text and caption."""
    b64 = base64.b64encode(fig.data).decode()
    title = html.escape(fig.title)
    return f"<figure><img alt='{title}' src='data:{fig.mime};base64,{b64}'><figcaption>{title}</figcaption></figure>"


def _html_block(block: Block) -> str:
    if isinstance(block, Paragraph):
        return f"<p>{html.escape(block.text)}</p>"
    if isinstance(block, Table):
        out = "<table><thead><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in block.header) + "</tr></thead><tbody>"
        out += "".join("<tr>" + "".join(_html_cell(c) for c in row) + "</tr>" for row in block.rows)
        return out + "</tbody></table>"
    if isinstance(block, Gallery):
        legend = f"<p>{html.escape(block.legend, quote=False)}</p>" if block.legend else ""
        return legend + "".join(_html_figure(f) for f in block.figures)
    if isinstance(block, Preformatted):
        return f"<pre>{html.escape(block.text)}</pre>"
    raise TypeError(f"unknown report block {type(block).__name__}")


def render_html(page_title: str, heading: str, sections: Sequence[Section]) -> str:
    """A self-contained HTML page (figures embedded as base64)."""
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(page_title)}"
             f"</title><style>{HTML_STYLE}</style></head><body><h1>{html.escape(heading, quote=False)}</h1>"]
    for section in sections:
        parts.append(f"<h2>{html.escape(section.title)}</h2>" + "".join(_html_block(b) for b in section.blocks))
    parts.append("</body></html>")
    return "".join(parts)


# ------------------------------------------------------------------------------- Markdown


def _md_block(block: Block) -> str:
    if isinstance(block, Paragraph):
        return block.text + "\n"
    if isinstance(block, Table):
        out = "| " + " | ".join(block.header) + " |\n|" + "---|" * len(block.header) + "\n"
        return out + "".join("| " + " | ".join(c.text.replace("|", "/") for c in row) + " |\n" for row in block.rows)
    if isinstance(block, Gallery):
        if block.captions:
            return "".join(f"![{f.title}]({f.file})\n\n{f.title}\n\n" for f in block.figures)
        return "".join(f"![{f.title}]({f.file})\n" for f in block.figures)
    if isinstance(block, Preformatted):
        return f"```{block.language}\n{block.text}\n```\n"
    raise TypeError(f"unknown report block {type(block).__name__}")


def render_markdown(heading: str, sections: Sequence[Section]) -> str:
    """The same document as Markdown (figures linked, not embedded)."""
    return f"# {heading}\n" + "".join(
        f"\n## {s.title}\n\n" + "\n".join(_md_block(b) for b in s.blocks) for s in sections
    )
