"""The API reference (docs/api/) covers moprl's public API: every name in every subpackage's ``__all__``.

The pages list their objects as mkdocstrings directives (``::: moprl.envs.MazeEnv``), one per
name, so a new public name fails this test until it has an entry; ``mkdocs build --strict``
(CI) then renders them. A name re-exported from another subpackage (``moprl.baselines.SACAgent``
is ``moprl.agents.SACAgent``) is covered by the entry of the object it names.
"""

from __future__ import annotations

import importlib
import importlib.util
import pkgutil
import re
from pathlib import Path

import pytest

import moprl

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"
DIRECTIVE = re.compile(r"^:::\s+(?P<path>[\w.]+)\s*$", re.MULTILINE)
SUBPACKAGES = sorted(m.name for m in pkgutil.iter_modules(moprl.__path__) if m.ispkg)


def _resolve(path: str):
    """The object a dotted path names (the longest importable module prefix, then attributes)."""
    parts = path.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError as err:
            if err.name is not None and not ".".join(parts[:i]).startswith(err.name):
                raise  # the module exists but one of its own imports is missing
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(f"nothing importable in {path!r}")


def _directives() -> dict[str, list[str]]:
    return {page.stem: DIRECTIVE.findall(page.read_text()) for page in sorted(API.glob("*.md"))}


def test_every_subpackage_has_an_api_page_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    missing_page = [s for s in SUBPACKAGES if not (API / f"{s}.md").is_file()]
    assert not missing_page, f"no API page for moprl.{missing_page}: add docs/api/<name>.md (see docs/api/envs.md)"
    missing_nav = [s for s in SUBPACKAGES if not re.search(rf"^\s*- [^:\n]+: api/{s}\.md\s*$", nav, re.MULTILINE)]
    assert not missing_nav, f"docs/api/{missing_nav}.md not in mkdocs.yml's nav (under 'API reference')"


def test_every_api_entry_names_an_object():
    for page, paths in _directives().items():
        assert paths, f"docs/api/{page}.md has no ::: entry"
        for path in paths:
            assert path.startswith("moprl."), f"docs/api/{page}.md documents {path!r}, outside moprl"
            try:
                _resolve(path)
            except (ImportError, AttributeError) as err:
                raise AssertionError(f"docs/api/{page}.md: '::: {path}' names nothing ({err})") from err


@pytest.mark.parametrize("sub", SUBPACKAGES)
def test_every_public_name_has_an_api_entry(sub):
    module = importlib.import_module(f"moprl.{sub}")
    public = getattr(module, "__all__", None)
    assert public, f"moprl.{sub} has no __all__: list its public names there"
    documented = {id(_resolve(path)) for paths in _directives().values() for path in paths}
    missing = [name for name in public if id(getattr(module, name)) not in documented]
    assert not missing, (f"moprl.{sub}.__all__ names {missing} but no API page documents them: add "
                         f"'::: moprl.{sub}.<name>' lines to docs/api/{sub}.md")


def test_the_missing_entry_check_can_fail():
    documented = {id(_resolve(path)) for paths in _directives().values() for path in paths}
    from moprl.envs import ground_truth

    assert id(ground_truth.hopper_rotations) not in documented  # public in its module, not in moprl.envs


def test_sphinx_roles_become_optional_cross_references():
    spec = importlib.util.spec_from_file_location("roles", API / "_griffe_sphinx_roles.py")
    roles = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(roles)
    text = "see :class:`~moprl.envs.MazeEnv`, :func:`moprl.envs.maze_cost` and :meth:`the rows <moprl.x.Y.z>`"
    out = roles._ROLE.sub(lambda m: roles._replace(None, m), text)
    assert out == ('see <autoref identifier="moprl.envs.MazeEnv" optional><code>MazeEnv</code></autoref>, '
                   '<autoref identifier="moprl.envs.maze_cost" optional><code>moprl.envs.maze_cost</code></autoref>'
                   ' and <autoref identifier="moprl.x.Y.z" optional><code>the rows</code></autoref>')
