"""Griffe extension for the API pages: Sphinx markup and doctests as Markdown.

Sphinx roles (``:class:`~nmpc_gym.models.Model```) and double backticks become Markdown
code spans (``Model``; a ``~`` keeps the last name only).

The package's docstrings carry doctests (``>>>`` lines, run by ``pytest
--doctest-modules``) in module text and in ``Example:`` paragraphs; Markdown would read
``>>>`` as nested quotes and ``x["a"][0]`` as a link reference. Each run of ``>>>`` /
``...`` lines and their expected output (up to the next blank line) is fenced as
``python`` code, at its own indentation.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:class|meth|func|attr|mod|data|obj|exc):`(~?)([^`<]*?)(?:\s*<[^>]*>)?`")


def rst_to_md(text: str) -> str:
    """Sphinx roles and double backticks as Markdown code spans."""
    text = _ROLE.sub(
        lambda m: f"`{m.group(2).rsplit('.', 1)[-1] if m.group(1) else m.group(2)}`", text
    )
    return text.replace("``", "`")


def fence_doctests(text: str) -> str:
    out: list[str] = []
    lines = text.split("\n")
    i = 0
    while i < len(lines):
        stripped = lines[i].lstrip()
        if not stripped.startswith(">>>"):
            out.append(lines[i])
            i += 1
            continue
        indent = lines[i][: len(lines[i]) - len(stripped)]
        block = []
        while i < len(lines) and lines[i].strip() and lines[i].startswith(indent):
            block.append(lines[i][len(indent) :])
            i += 1
        out += [f"{indent}```python", *(indent + b for b in block), f"{indent}```"]
    return "\n".join(out)


class DoctestFences(griffe.Extension):
    """Fence the doctests of every docstring griffe loads."""

    def on_instance(self, *, obj: Any, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = fence_doctests(rst_to_md(obj.docstring.value))
