"""Make gavision's plain-text docstrings valid reStructuredText before napoleon reads them.

gavision's docstrings are written to be read in a terminal (``help()``, the source): their
equations are plain text, ``|x - R y R~|^2`` and indented display lines such as::

    Solves
        dst_i = R src_i R~ + t
    for ...

In reST, ``|...|`` is a substitution reference and an indented line right after a
paragraph is an error.  This hook (run on ``autodoc-process-docstring`` before napoleon)
keeps the text as written and only changes its mark-up:

* a display block (lines indented deeper than the paragraph they follow, without a blank
  line between) becomes a literal block, so equations keep their layout;
* ``|`` and a ``*`` that opens no emphasis are escaped outside inline literals, roles and
  literal blocks;
* ``Examples`` / ``Example`` sections and doctest lines are left untouched.

It edits only the rendered copy; the source docstrings (and the doctests) stay as they are.
"""

from __future__ import annotations

import re
from typing import Any

GOOGLE_HEADERS = re.compile(
    r"^(Args|Arguments|Parameters|Params|Returns?|Yields?|Raises|Attributes|Keyword Args|"
    r"Keyword Arguments|Other Parameters|Warns|Notes?|References|See Also|Warnings?|Todo|"
    r"Methods|Examples?)\s*:\s*$"
)
EXAMPLE_HEADERS = re.compile(r"^(Examples?)\s*:?\s*$")
ARG_SECTIONS = re.compile(
    r"^(Args|Arguments|Parameters|Params|Returns?|Yields?|Raises|Attributes|Keyword Args|"
    r"Keyword Arguments|Other Parameters|Warns)\s*:?\s*$"
)
DEFINITION = re.compile(r"^\s*[\w*][\w, *]* : \S")
BULLET = re.compile(r"^(\s*)([*+-]|\d+[.)]|\(\w\)|\w[.)])\s+")
ROLE_OR_LITERAL = re.compile(
    r"(:[\w:.-]+:`[^`]*`|``.*?``|`[^`]+`_?|(?<![\w\\*])\*[^\s*](?:[^*]*[^\s*])?\*(?![\w*]))"
)
NUMPY_ENTRY = re.compile(r"^[\w*][\w, *]*(\s:\s.*)?$")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


def _continuation_indent(line: str) -> int:
    m = BULLET.match(line)
    return len(m.group(0)) if m else _indent(line)


def _escape_text(text: str) -> str:
    """Escape | and stray * in a run of text that holds no literal spans."""
    text = text.replace("|", r"\|")
    # '*' that does not open emphasis: one followed by space / digit / ')' or preceded by a
    # word character or ')' (products such as R*x, (..., *S), "*groups" in prose).
    text = re.sub(r"(?<=[\w)\]])\*(?!\*)", r"\*", text)
    text = re.sub(r"(?<![\\*\w])\*(?=[\w(])(?![^*\n]*\*(?:\W|$))", r"\*", text)
    return text


def _escape_line(line: str, state: dict[str, bool]) -> str:
    """Escape outside ``literals`` and roles; an inline literal may span lines."""
    out = []
    rest = line
    if state["in_literal"]:
        end = rest.find("``")
        if end < 0:
            return line
        out.append(rest[: end + 2])
        rest = rest[end + 2:]
        state["in_literal"] = False
    pos = 0
    for m in ROLE_OR_LITERAL.finditer(rest):
        out.append(_escape_text(rest[pos:m.start()]))
        out.append(m.group(0))
        pos = m.end()
    tail = rest[pos:]
    start = tail.find("``")
    if start >= 0:  # a literal opened here and closed on a later line
        out.append(_escape_text(tail[:start]))
        out.append(tail[start:])
        state["in_literal"] = True
    else:
        out.append(_escape_text(tail))
    return "".join(out)


def fix_lines(lines: list[str]) -> list[str]:
    out: list[str] = []
    state = {"in_literal": False}
    in_example = False
    in_args = False
    numpy_section = False
    section_base: int | None = None
    in_literal_block = False
    literal_base = 0
    prev_cont: int | None = None  # continuation indent of the previous non-blank line
    prev_blank = True
    prev_line = ""
    i = 0
    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        ind = _indent(line)
        # section bookkeeping
        numpy_header = bool(stripped) and ind == 0 and re.fullmatch(r"-{3,}", nxt.strip() or "x")
        if ind == 0 and stripped and (GOOGLE_HEADERS.match(stripped) or numpy_header):
            in_example = bool(EXAMPLE_HEADERS.match(stripped.rstrip(":")))
            in_args = bool(ARG_SECTIONS.match(stripped))
            section_base = None
            numpy_section = bool(numpy_header)
            in_literal_block = False
            state["in_literal"] = False
            out.append(line)
            if numpy_header:
                out.append(nxt)
                i += 1
            prev_cont, prev_blank, prev_line = None, False, line
            i += 1
            continue
        if in_example or stripped.startswith(">>>") or stripped.startswith("..."):
            out.append(line)
            prev_cont, prev_blank, prev_line = _continuation_indent(line), not stripped, line
            i += 1
            continue
        if not stripped:
            out.append(line)
            prev_blank = True
            i += 1
            continue
        if in_literal_block:
            if ind > literal_base:
                out.append(line)
                i += 1
                continue
            out.append("")  # end of the display block
            in_literal_block = False
            prev_blank = True
        if (not in_args and not prev_blank and prev_cont is not None and ind < _indent(prev_line)
                and not in_literal_block):
            out.append("")  # a dedent ends a list or definition body: reST wants a blank line
            prev_blank = True
        if not prev_blank and DEFINITION.match(prev_line) and ind > _indent(prev_line):
            out.append(_escape_line(line, state))  # the body of "name : type"
            prev_cont, prev_blank, prev_line = ind, False, line
            i += 1
            continue
        starts_display = (
            not prev_blank
            and prev_cont is not None
            and ind > prev_cont
            and not prev_line.rstrip().endswith("::")
        )
        if starts_display:
            base = prev_cont
            out.extend(["", " " * base + "::", ""])
            out.append(line)
            in_literal_block = True
            literal_base = base
            state["in_literal"] = False
            i += 1
            continue
        if (in_args and numpy_section and ind == 0 and prev_blank
                and not NUMPY_ENTRY.match(stripped)):
            # prose after a NumPy-style field list: napoleon would read it as one more field
            out.extend(["Notes", "-----"])
            in_args = numpy_section = False
        if in_args and section_base is None:
            section_base = ind
        if in_args and ind == section_base:
            # an entry ("name: text" / "name : type"): its continuation lines are indented
            # by the description's indent, which is the next non-blank line's
            head, sep, body = line.partition(": ") if ": " in line else (line, "", "")
            out.append(head + sep + _escape_line(body, state) if sep else line)
            j = i + 1
            while j < len(lines) and not lines[j].strip():
                j += 1
            nind = _indent(lines[j]) if j < len(lines) else ind
            prev_cont = max(ind, nind) if j == i + 1 else ind
            prev_blank, prev_line = False, line
            i += 1
            continue
        if stripped.startswith(".. ") or prev_line.rstrip().endswith("::") and ind > _indent(
                prev_line):
            out.append(line)
        else:
            out.append(_escape_line(line, state))
        prev_cont, prev_blank, prev_line = _continuation_indent(line), False, line
        i += 1
    return out


def _process(app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    if not name.startswith("gavision"):
        return
    lines[:] = fix_lines(lines)


def setup(app: Any) -> dict[str, Any]:
    app.connect("autodoc-process-docstring", _process, priority=400)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
