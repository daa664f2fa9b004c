"""Griffe extension: render the reST bits of the numpy-style docstrings in Markdown.

The docstrings are written for numpydoc: they cross-reference with Sphinx roles
(``:func:`run_closed_loop```, ``:mod:`.linear```, ``:class:`~pkg.mod.Name```) and introduce
literal blocks with ``::``. mkdocstrings renders docstrings as Markdown, where both would show
as raw text. Once a package is loaded, this extension rewrites each docstring in place:

- a role becomes an optional cross-reference, ``<autoref identifier="FULL.PATH" optional>``
  around the name in code style: a link when the target is in the reference, plain code
  otherwise (a role naming something outside the reference is not an error, as in Sphinx
  without ``nitpicky``);
- ``Text::`` ending a paragraph becomes ``Text:`` (the indented block after it is already a
  Markdown code block), and a ``::`` alone on its line is dropped.

Names resolve like Sphinx's Python domain: ``.name`` from the current module (then its
package), otherwise from the object's scope outwards, otherwise as written.
"""

from __future__ import annotations

import html
import re
from typing import Any

from griffe import (
    AliasResolutionError,
    CyclicAliasError,
    Extension,
    Module,
    NameResolutionError,
    Object,
)

_ROLE = re.compile(r":(?:py:)?(func|meth|class|mod|attr|data|obj|exc|const):`([^`]+)`")
_EXPLICIT_TITLE = re.compile(r"^(.+?)\s*<([^<>]+)>$")
_LITERAL_MARKER = re.compile(r"(?m)(?<=\S)::$")
_LONE_LITERAL_MARKER = re.compile(r"(?m)^[ \t]*::[ \t]*$")


def _lookup(root: Object, path: str) -> str | None:
    """The path of the object that ``path`` names in ``root``'s package (aliases followed)."""
    package = root.package
    if path == package.path:
        return path
    if not path.startswith(package.path + "."):
        return None
    obj: Any = package
    for part in path[len(package.path) + 1 :].split("."):
        try:
            obj = obj.members[part]
        except (KeyError, AttributeError):
            return None
    return obj.target_path if obj.is_alias else obj.path


def _resolve(obj: Object, target: str) -> str:
    """The full path that ``target`` names in the scope of ``obj``."""
    module = obj.module
    if target.startswith("."):
        name = target.lstrip(".")
        ups = len(target) - len(name) - 1
        base = module.path.split(".")
        bases = [base[: len(base) - ups] if ups else base]
        if not ups:
            bases.append(base[:-1])
        for candidate in (".".join([*b, name]) for b in bases if b):
            if found := _lookup(obj, candidate):
                return found
        return ".".join([*bases[0], name])
    head, _, rest = target.partition(".")
    scope: Object | None = obj
    while scope is not None:
        try:
            resolved = scope.resolve(head)
        except (NameResolutionError, AliasResolutionError, CyclicAliasError):
            scope = scope.parent
            continue
        return f"{resolved}.{rest}" if rest else resolved
    return target


def _role(obj: Object, match: re.Match[str]) -> str:
    text = match.group(2).strip()
    explicit = _EXPLICIT_TITLE.match(text)
    if explicit:
        title, target = explicit.group(1), explicit.group(2)
    else:
        target = text.lstrip("~")
        title = target.rsplit(".", 1)[-1] if text.startswith("~") else target
        title = title.lstrip(".") or title
    identifier = html.escape(_resolve(obj, target), quote=True)
    code = f"<code>{html.escape(title)}</code>"
    return f'<autoref identifier="{identifier}" optional>{code}</autoref>'


def convert(text: str, obj: Object) -> str:
    """The Markdown form of the docstring ``text`` of ``obj``."""
    text = _ROLE.sub(lambda m: _role(obj, m), text)
    text = _LONE_LITERAL_MARKER.sub("", text)
    text = _LITERAL_MARKER.sub(":", text)
    return text


def _walk(obj: Object):
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _walk(member)


class SphinxRoles(Extension):
    """Rewrite Sphinx roles and ``::`` markers of every docstring in a loaded package."""

    def on_package(self, *, pkg: Module, **kwargs: Any) -> None:
        for obj in _walk(pkg):
            if obj.docstring is not None:
                obj.docstring.value = convert(obj.docstring.value, obj)
