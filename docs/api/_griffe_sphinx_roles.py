"""A griffe extension for the API pages: Sphinx roles in moprl's docstrings become cross-references.

moprl's Google-style docstrings name other objects with Sphinx roles
(``:class:`~moprl.envs.MazeEnv```, ``:meth:`Domain.make_env```, ``:func:`title <target>```),
which mkdocstrings would print as they are. Before the docstrings are parsed, each role is
replaced by an *optional* autorefs reference: a link where the target is documented on an
API page, plain code where it is not (a private helper, a TorchRL class), and no warning
either way. ``~`` shows only the last part of the name, as in Sphinx. A relative target is
resolved in the scope of the object whose docstring holds it.

Loaded by mkdocs.yml (``plugins.mkdocstrings.handlers.python.options.extensions``).
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|obj|exc|const):`(?P<body>[^`]+)`")
_TITLED = re.compile(r"^(?P<title>.+?)\s*<(?P<target>[^<>]+)>$")


def _qualify(obj: griffe.Object, target: str) -> str:
    """The full path of ``target`` as seen from ``obj`` (unchanged if griffe cannot resolve it)."""
    if target.startswith("moprl.") or target == "moprl":
        return target
    head, _, rest = target.partition(".")
    for scope in (obj, obj.parent):
        if scope is None:
            continue
        try:
            full = scope.resolve(head)
        except (griffe.NameResolutionError, AttributeError, KeyError):
            continue
        return f"{full}.{rest}" if rest else full
    return target


def _replace(obj: griffe.Object, match: re.Match[str]) -> str:
    body = match["body"].strip()
    titled = _TITLED.match(body)
    if titled:
        title, target = titled["title"], titled["target"].strip()
    else:
        target = body.lstrip("~")
        title = target.rsplit(".", 1)[-1] if body.startswith("~") else target
    target = target.lstrip("~").rstrip("()")
    return f'<autoref identifier="{_qualify(obj, target)}" optional><code>{title}</code></autoref>'


class SphinxRoles(griffe.Extension):
    """Rewrites the Sphinx roles of every docstring griffe loads (see the module docstring)."""

    def on_object(self, *, obj: griffe.Object, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if obj.is_alias or obj.docstring is None:
            return
        value = obj.docstring.value
        if ":`" in value:
            obj.docstring.value = _ROLE.sub(lambda m: _replace(obj, m), value)
