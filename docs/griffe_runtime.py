"""Griffe extensions of the site: docstrings completed at import, and field comments.

The env docstrings hold a placeholder (``{observation_table}``) that their module
replaces with the table generated from the observation's declaration; static analysis,
which the site uses for speed, sees only the placeholder. For an object whose docstring
has one, this reads ``__doc__`` from the imported object instead, so the page shows what
``help()`` shows.
"""

from __future__ import annotations

import inspect
import io
import re
import tokenize
from typing import Any

import griffe

_PLACEHOLDER = re.compile(r"\{[a-z_]+\}")


class RuntimeDocstrings(griffe.Extension):
    """Replace a docstring holding a ``{placeholder}`` by the imported object's."""

    def on_object(self, *, obj: Any, loader: Any, **kwargs: Any) -> None:
        if obj.is_alias or obj.docstring is None:
            return
        if not _PLACEHOLDER.search(obj.docstring.value):
            return
        runtime = inspect.getdoc(griffe.dynamic_import(obj.path))
        if runtime:
            obj.docstring.value = runtime


class FieldComments(griffe.Extension):
    """A class attribute without a docstring takes its line's trailing comment.

    The house style puts a field's unit in a comment (``mass: float = 5.0  # kg``); this
    shows it on the page beside the field.
    """

    def on_attribute(self, *, attr: Any, loader: Any, **kwargs: Any) -> None:
        if attr.docstring is not None or not attr.parent.is_class or attr.lineno is None:
            return
        try:
            line = loader.lines_collection[attr.filepath][attr.lineno - 1]
            tokens = list(tokenize.generate_tokens(io.StringIO(line).readline))
        except (KeyError, IndexError, tokenize.TokenError, SyntaxError):
            return
        comments = [t.string for t in tokens if t.type == tokenize.COMMENT]
        text = comments[0].lstrip("#").strip() if comments else ""
        if text and not text.startswith(("fmt:", "noqa", "type:")):
            attr.docstring = griffe.Docstring(text, parent=attr)
