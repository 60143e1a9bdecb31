"""Figures typed into docs/*.md by hand: where they stand and whether their text says where they came from.

    python3 tools/doc_numbers.py [--list] [--unsourced] [DOC.md ...]

A *figure* is a decimal number with a unit (``0.015 m``, ``0.43 pp``, ``3.6 s``, ``12 %``
with a decimal point, ``1.2 x``...): what a run or a measurement prints, not a count or an
equation number. Figures inside the generated blocks (``<!-- figures KEY ... -->``,
:mod:`fitorobot_nav.app.doc_figures`, checked by tests/test_doc_figures.py), inside the
experiments' generated part of docs/results.md (:mod:`fitorobot_nav.reporting.results_doc`)
and in docs/parameters.md (generated from the parameter classes, checked by
tests/test_docs.py) are not counted: they come from commands. Every other figure is
counted with its paragraph (lines between blank lines; a table is one paragraph, and the
paragraph just before a table is its caption, read with it), which is *sourced* when it
names a command (```fitorobot-nav ...```, ```python3 ...```) and a commit (seven or more
hex digits, or a ``bench-*.json`` file), *command only* when it names a command, and
*unsourced* otherwise. A section's heading and the first paragraph under it speak for the
whole section (down to the next heading of its level or above): a command or a commit
named there counts for every paragraph in it. A configured value written in a sentence
("the 0.25 m goal tolerance") counts too: the tool reads text, it does not know which
number is a setting; the list (``--list``) is for a reader to judge.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FIGURE = re.compile(r"(?<![\w.])[-+]?\d+\.\d+\s*(?:m/s|mm|ms|m|%|pp|percentage points|s|deg|kJ|x|px|Hz|rad)(?![\w/])")
COMMAND = re.compile(r"`(?:fitorobot-nav|python3?) [^`]+`")
COMMIT = re.compile(r"(?<![\w.])[0-9a-f]{7,40}(?![\w.])|bench-[\w-]+\.json")
HEADING = re.compile(r"^(#{1,6}) ")
GENERATED_DOCS = ("parameters.md",)


@dataclass(frozen=True)
class Paragraph:
    doc: str
    line: int  # first line, 1-based, in the file
    text: str
    figures: int
    command: bool
    commit: bool

    @property
    def kind(self) -> str:
        return "sourced" if self.command and self.commit else "command only" if self.command else "unsourced"


def hand_typed(text: str) -> str:
    """``text`` with the generated parts blanked (their lines kept, so line numbers hold)."""
    from fitorobot_nav.app import doc_figures as df
    from fitorobot_nav.reporting import results_doc as rd

    spans = [(m.start(), text.index(df.END, m.end()) + len(df.END)) for m in df.BEGIN.finditer(text)]
    if rd.BEGIN in text:
        spans.append((text.index(rd.BEGIN), text.index(rd.END) + len(rd.END)))
    out = text
    for a, b in sorted(spans, reverse=True):
        out = out[:a] + re.sub(r"[^\n]", " ", out[a:b]) + out[b:]
    return out


def paragraphs(path: Path) -> list[Paragraph]:
    text = hand_typed(path.read_text(encoding="utf-8"))
    out: list[Paragraph] = []
    sections: list[tuple[int, str]] = []  # (heading level, its heading and first paragraph)
    start, buf, caption, fresh = 1, [], "", False  # type: ignore[var-annotated]
    for n, line in enumerate([*text.split("\n"), ""], 1):
        heading = HEADING.match(line)
        if heading and not buf:
            level = len(heading.group(1))
            sections = [*(sec for sec in sections if sec[0] < level), (level, line)]
            caption, fresh = "", True
            continue
        if line.strip():
            if not buf:
                start = n
            buf.append(line)
            continue
        if buf:
            body = "\n".join(buf)
            if fresh and sections:  # the section's first paragraph speaks for it
                sections[-1] = (sections[-1][0], sections[-1][1] + "\n" + body)
                fresh = False
            about = "\n".join([*(sec[1] for sec in sections), caption if body.lstrip().startswith("|") else "", body])
            k = len(FIGURE.findall(body))
            if k:
                out.append(Paragraph(path.name, start, body, k, bool(COMMAND.search(about)), bool(COMMIT.search(about))))
            caption, buf = body, []
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("docs", nargs="*", help="the documents (default: every docs/*.md)")
    p.add_argument("--list", action="store_true", help="print each paragraph's first line, its figures and kind")
    p.add_argument("--unsourced", action="store_true", help="with --list: only the paragraphs not sourced")
    args = p.parse_args(argv)
    docs = [Path(d) for d in args.docs] or sorted((ROOT / "docs").glob("*.md"))
    total = {"sourced": 0, "command only": 0, "unsourced": 0}
    for d in docs:
        if d.name in GENERATED_DOCS:
            continue
        per = {"sourced": 0, "command only": 0, "unsourced": 0}
        for para in paragraphs(d):
            per[para.kind] += para.figures
            if args.list and not (args.unsourced and para.kind == "sourced"):
                first = para.text.split("\n", 1)[0].strip()
                print(f"  {d.name}:{para.line}  [{para.figures} {para.kind}]  {first[:110]}")
        print(f"{d.name}: {sum(per.values())} figures ({', '.join(f'{v} {k}' for k, v in per.items())})")
        for k, v in per.items():
            total[k] += v
    print(f"all: {sum(total.values())} figures typed by hand outside generated blocks "
          f"({', '.join(f'{v} {k}' for k, v in total.items())})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
