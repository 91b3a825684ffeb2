"""A report as a list of blocks (headings, paragraphs, tables, images, links) and its two
renderings: Markdown (images as files beside it) and one self-contained HTML page (images
inlined as data URIs, no external resource; a link points at a file beside the page)."""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 2


@dataclass(frozen=True)
class Para:
    text: str


@dataclass(frozen=True)
class Table:
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]


@dataclass(frozen=True)
class Image:
    """An image file under the report directory (``rel``), with its alt text and caption."""

    rel: str
    data: bytes
    mime: str
    alt: str
    caption: str = ""


@dataclass(frozen=True)
class Link:
    """A file under the report directory (``rel``) linked, not inlined (e.g. a recording)."""

    rel: str
    text: str
    caption: str = ""


Block = Heading | Para | Table | Image | Link


def _md_cell(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ")


def to_markdown(title: str, blocks: Sequence[Block]) -> str:
    out = [f"# {title}", ""]
    for b in blocks:
        if isinstance(b, Heading):
            out += [f"{'#' * b.level} {b.text}", ""]
        elif isinstance(b, Para):
            out += [b.text, ""]
        elif isinstance(b, Table):
            out.append("| " + " | ".join(_md_cell(h) for h in b.header) + " |")
            out.append("|" + "---|" * len(b.header))
            out += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in b.rows]
            out.append("")
        elif isinstance(b, Link):
            out += [f"[{b.text}]({b.rel})" + (f": {b.caption}" if b.caption else ""), ""]
        else:
            out += [f"![{b.alt}]({b.rel})", ""]
            if b.caption:
                out += [f"*{b.caption}*", ""]
    return "\n".join(out)


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 24px auto;
       max-width: 1180px; color: #222; line-height: 1.45; padding: 0 16px; }
h1 { border-bottom: 2px solid #2a7; padding-bottom: 6px; }
h2 { margin-top: 36px; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 10px 0 18px; font-size: 14px; }
th, td { border: 1px solid #ccc; padding: 4px 9px; text-align: left; vertical-align: top; }
th { background: #f0f4f2; }
tr:nth-child(even) td { background: #fafafa; }
figure { margin: 10px 0 22px; }
figcaption { font-size: 13px; color: #555; }
img { max-width: 100%; border: 1px solid #eee; }
code { background: #f4f4f4; padding: 1px 4px; }
"""


def _inline(text: str) -> str:
    """HTML-escape, then render the Markdown subset the blocks use: `code` and **bold**."""
    s = html.escape(text)
    parts = s.split("`")
    s = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    parts = s.split("**")
    return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))


def to_html(title: str, blocks: Sequence[Block]) -> str:
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    for b in blocks:
        if isinstance(b, Heading):
            out.append(f"<h{b.level}>{_inline(b.text)}</h{b.level}>")
        elif isinstance(b, Para):
            out.append(f"<p>{_inline(b.text)}</p>")
        elif isinstance(b, Table):
            out.append("<table><thead><tr>")
            out += [f"<th>{_inline(h)}</th>" for h in b.header]
            out.append("</tr></thead><tbody>")
            for r in b.rows:
                out.append("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>")
            out.append("</tbody></table>")
        elif isinstance(b, Link):
            cap = f": {_inline(b.caption)}" if b.caption else ""
            out.append(f'<p><a href="{html.escape(b.rel)}">{html.escape(b.text)}</a>{cap}</p>')
        else:
            uri = f"data:{b.mime};base64,{base64.b64encode(b.data).decode('ascii')}"
            cap = f"<figcaption>{_inline(b.caption)}</figcaption>" if b.caption else ""
            out.append(f'<figure><img src="{uri}" alt="{html.escape(b.alt)}">{cap}</figure>')
    out.append("</body></html>")
    return "\n".join(out)


# --------------------------------------------------------------------------- derived figures
