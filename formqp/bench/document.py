"""A small document model rendered to Markdown and to self-contained HTML."""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Document"]


@dataclass
class Document:
    """Headings, paragraphs, lists, tables and figures, in order."""

    blocks: list[tuple[str, Any]] = field(default_factory=list)

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", (level, text)))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def items(self, lines: Sequence[str]) -> None:
        self.blocks.append(("ul", list(lines)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
        self.blocks.append(("table", (list(header), [list(r) for r in rows])))

    def figure(self, name: str, alt: str, png: bytes) -> None:
        self.blocks.append(("img", (name, alt, png)))

    def markdown(self) -> str:
        out = []
        for kind, data in self.blocks:
            if kind == "h":
                out.append("#" * data[0] + " " + data[1])
            elif kind == "p":
                out.append(data)
            elif kind == "ul":
                out.append("\n".join(f"- {line}" for line in data))
            elif kind == "table":
                header, rows = data
                lines = ["| " + " | ".join(header) + " |",
                         "|" + "|".join("---" if i == 0 else "---:" for i in range(len(header)))
                         + "|"]
                lines += ["| " + " | ".join(r) + " |" for r in rows]
                out.append("\n".join(lines))
            elif kind == "img":
                out.append(f"![{data[1]}](figures/{data[0]})")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        def inline(text: str) -> str:
            # The Markdown text uses `code` and **bold** only.
            parts = html.escape(text).split("`")
            text = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
            parts = text.split("**")
            return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))

        body = []
        for kind, data in self.blocks:
            if kind == "h":
                body.append(f"<h{data[0]}>{inline(data[1])}</h{data[0]}>")
            elif kind == "p":
                body.append(f"<p>{inline(data)}</p>")
            elif kind == "ul":
                body.append("<ul>" + "".join(f"<li>{inline(x)}</li>" for x in data) + "</ul>")
            elif kind == "table":
                header, rows = data
                head = "".join(f"<th>{inline(x)}</th>" for x in header)
                cells = "".join("<tr>" + "".join(f"<td>{inline(x)}</td>" for x in r) + "</tr>"
                                for r in rows)
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{cells}</tbody>"
                            "</table>")
            elif kind == "img":
                data64 = base64.b64encode(data[2]).decode("ascii")
                body.append(f'<figure><img alt="{html.escape(data[1])}" '
                            f'src="data:image/png;base64,{data64}"><figcaption>'
                            f"{inline(data[1])}</figcaption></figure>")
        style = ("body{font-family:sans-serif;max-width:1150px;margin:2em auto;padding:0 1em;"
                 "line-height:1.4}table{border-collapse:collapse;margin:1em 0;font-size:90%}"
                 "th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}"
                 "th:first-child,td:first-child{text-align:left}th{background:#f3f3f3}"
                 "img{max-width:100%}code{background:#f3f3f3;padding:0 3px}")
        return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>"
                f"{html.escape(title)}</title><style>{style}</style></head><body>\n"
                + "\n".join(body) + "\n</body></html>\n")
