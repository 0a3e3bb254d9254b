"""Griffe extension: the docstrings' reStructuredText markup, read as the site's Markdown.

The docstrings are written for ``help()`` and Sphinx-style readers: cross-references such as
``:class:`~torchfield.field.NeuralField``` and ``.. math::`` blocks. On the site a role becomes
inline code of the name it shows (the last dotted part with ``~``), and a math block becomes a
``$$ ... $$`` display that arithmatex renders.
"""

from __future__ import annotations

import re
import textwrap
from typing import Any

import griffe

ROLE = re.compile(r":(?:class|func|meth|mod|attr|data|exc|obj):`(~?)([^`]+)`")
MATH = re.compile(r"^(?P<indent>[ \t]*)\.\. math::[ \t]*\n(?P<body>(?:(?P=indent)[ \t]+\S.*\n|[ \t]*\n)+)", re.M)


def _role(match: re.Match) -> str:
    short, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if short else target}`"


def _math(match: re.Match) -> str:
    body = textwrap.dedent(match.group("body")).strip("\n")
    indent = match.group("indent")
    return f"{indent}$$\n{textwrap.indent(body, indent)}\n{indent}$$\n\n"


def as_markdown(text: str) -> str:
    """``text`` with its roles as inline code and its math blocks as ``$$`` displays."""
    return ROLE.sub(_role, MATH.sub(_math, text + "\n")).rstrip("\n")


class SphinxMarkup(griffe.Extension):
    """Rewrites every docstring before mkdocstrings parses it."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = as_markdown(obj.docstring.value)
