"""What every emitter of text needs: the strict Jinja environment over the shipped
templates, and names of inputs made safe for a C comment.

The bottom of the emission layer: :mod:`pll_codegen.emit` (the controller's sources)
and :mod:`pll_codegen.board_header` (``board_config.h``) both render through it, so
neither needs the other.
"""
from __future__ import annotations

from importlib import resources

import jinja2

from .provenance import comment_safe_name  # noqa: F401  (re-exported)

__all__ = ["template_environment", "comment_safe_name"]


def template_environment() -> jinja2.Environment:
    """The strict Jinja environment over the shipped templates."""
    root = resources.files("pll_codegen.templates")
    loader = jinja2.FunctionLoader(lambda name: root.joinpath(name).read_text(encoding="utf-8"))
    return jinja2.Environment(loader=loader, undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True, autoescape=False)
