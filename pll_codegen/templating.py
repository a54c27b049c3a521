"""What every emitter of text needs: the strict Jinja environment over the shipped
templates, and names of inputs made safe for a C comment.

The bottom of the emission layer: :mod:`pll_codegen.emit` (the controller's sources)
and :mod:`pll_codegen.board_header` (``board_config.h``) both render through it, so
neither needs the other.
"""
from __future__ import annotations

import hashlib
from importlib import resources

import jinja2

__all__ = ["template_environment", "comment_safe_name"]


def template_environment() -> jinja2.Environment:
    """The strict Jinja environment over the shipped templates."""
    root = resources.files("pll_codegen.templates")
    loader = jinja2.FunctionLoader(lambda name: root.joinpath(name).read_text(encoding="utf-8"))
    return jinja2.Environment(loader=loader, undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True, autoescape=False)


#: characters a configuration's name may keep in a generated comment; anything else
#: (``*/``, newlines, backslashes, quotes, non-ASCII) becomes ``_``
_SAFE_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-+/<>@= ")


def comment_safe_name(source: str, limit: int = 80) -> str:
    """``source`` (a file name, i.e. an input) as text that cannot leave a C comment.

    Characters outside a small set are replaced by ``_``; a name that had to change
    or be shortened gets the start of the sha256 of the original, so two names do
    not collapse silently. ``<default>`` and ordinary paths stay as they are.

    >>> comment_safe_name("<default>")
    '<default>'
    >>> "*/" in comment_safe_name("x*/\\nint evil;/*.toml")
    False
    """
    safe = "".join(c if c in _SAFE_NAME_CHARS else "_" for c in source)
    if safe == source and len(source) <= limit:
        return source
    digest = hashlib.sha256(source.encode("utf-8", "surrogateescape")).hexdigest()[:12]
    return f"{safe[:limit]} (name sanitised, sha256 {digest})"
