"""The wheel holds only ``moprl`` and ``moprl_recipes`` (and its dist-info), with their data files.

The wheel is built offline (``pip wheel --no-deps --no-build-isolation --no-index``) from a copy
of the packages, so that no ``build/`` folder in the checkout can leak stale files into it and
the checkout is left as it was. Then the unpacked wheel is imported on its own (the checkout off
the path): the recipes' configs compose from the package and the labeling page's static files
are where the app serves them from.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("moprl", "moprl_recipes")

CHECK_INSTALLED = """
import sys
from pathlib import Path
import moprl, moprl_recipes
here = Path(sys.argv[1])
for mod in (moprl, moprl_recipes):
    assert Path(mod.__file__).is_relative_to(here), f"{mod.__name__} imported from {mod.__file__}, not the wheel"
from hydra import compose, initialize_config_module
with initialize_config_module(config_module="moprl_recipes.conf", version_base="1.3"):
    cfg = compose("mop_rl", overrides=["domain=hopper"])
    assert cfg.domain.name == "hopper" and cfg.planner.horizon > 0, cfg
    assert compose("pebble").sac is not None
static = Path(moprl.__file__).parent / "labeling" / "static"
assert (static / "index.html").is_file(), sorted(static.iterdir())
print("ok")
"""


def _source_files(package: str, suffixes: tuple[str, ...]) -> set[str]:
    """The package's files with these suffixes, as paths relative to the repository root."""
    return {str(p.relative_to(ROOT)) for p in (ROOT / package).rglob("*")
            if p.is_file() and p.suffix in suffixes and "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    import setuptools

    have = tuple(int(p) for p in setuptools.__version__.split(".")[:2])
    assert have >= (70, 1), (f"setuptools {setuptools.__version__} cannot build the wheel without the `wheel` "
                             "package: pip install -c constraints.txt -e '.[test]' (the test extra brings >= 70.1)")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in PACKAGES:
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    env = dict(os.environ, PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                          "-q", "-w", str(tmp / "dist"), str(src)], cwd=tmp, env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    (path,) = (tmp / "dist").glob("moprl-*.whl")
    return path


def test_the_wheel_holds_only_moprl_and_moprl_recipes(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/", 1)[0] for n in names}
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert len(dist_info) == 1 and dist_info.pop().startswith("moprl-"), top
    assert top - {t for t in top if t.endswith(".dist-info")} == set(PACKAGES), top
    (top_level,) = [n for n in names if n.endswith(".dist-info/top_level.txt")] or [None]
    if top_level is not None:  # setuptools writes it: the import names the wheel installs
        assert set(zipfile.ZipFile(wheel).read(top_level).decode().split()) == set(PACKAGES)


def test_the_wheel_holds_every_module_config_and_static_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    wanted = set()
    for package in PACKAGES:
        wanted |= _source_files(package, (".py",))
    wanted |= _source_files("moprl_recipes", (".yaml",))
    static = {str(p.relative_to(ROOT)) for p in (ROOT / "moprl" / "labeling" / "static").iterdir() if p.is_file()}
    assert static and any(s.endswith("index.html") for s in static)
    assert any(n.startswith("moprl_recipes/conf/domain/") for n in wanted)
    wanted |= static
    missing = sorted(wanted - names)
    assert not missing, f"the wheel lacks {missing} (pyproject.toml: packages.find / package-data)"


def test_the_unpacked_wheel_imports_composes_its_configs_and_finds_its_static_files(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    env = dict(os.environ, PYTHONPATH=str(site), PYTHONSAFEPATH="1")
    out = subprocess.run([sys.executable, "-c", CHECK_INSTALLED, str(site)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stdout[-2000:] + out.stderr[-3000:]
