"""The wheel and the sdist built from the repository hold what an installed bushframe needs, once.

Slow: builds both with ``python -m build`` (the sdist, then the wheel from the
unpacked sdist), unless ``BUSHFRAME_DIST`` names a folder where ``.ci/run``
has just built them. Needs the clone (it compares with the repository).
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from pathlib import Path

import pytest

import bushframe

ROOT = Path(__file__).resolve().parents[1]
MODEL_NAMES = ["I", "II", "III", "IV-0", "IV-1", "IV-2"]
DATA_FILES = ["measured_dynamic_stiffness.csv", "measured_dynamic_stiffness.meta.yaml", "README.md"]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> Path:
    """Folder with one ``bushframe-*.whl`` and one ``bushframe-*.tar.gz``."""
    given = os.environ.get("BUSHFRAME_DIST")
    if given:
        return Path(given)
    if importlib.util.find_spec("build") is None:
        pytest.skip("the 'build' package is not installed (pip install '.[build]')")
    out = tmp_path_factory.mktemp("dist")
    res = subprocess.run([sys.executable, "-m", "build", "--outdir", str(out), str(ROOT)], capture_output=True,
                         text=True, timeout=900)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return out


def _one(folder: Path, pattern: str) -> Path:
    found = sorted(folder.glob(pattern))
    assert len(found) == 1, f"expected one {pattern} in {folder}, found {found}"
    return found[0]


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def test_the_wheel_ships_the_models_the_data_and_every_module(dist):
    wheel = zipfile.ZipFile(_one(dist, f"bushframe-{bushframe.__version__}-*.whl"))
    names = set(wheel.namelist())
    for n in MODEL_NAMES:
        assert wheel.read(f"bushframe/model_defs/{n}.yaml") == (ROOT / "model_defs" / f"{n}.yaml").read_bytes()
    for f in DATA_FILES:
        assert wheel.read(f"bushframe/example_data/{f}") == (ROOT / "examples" / "data" / f).read_bytes()
    # every module of the packages (a subpackage missing from [tool.setuptools] packages breaks the wheel)
    for top, target in (("bushframe", "bushframe"), ("plugins", "bushframe_plugins")):
        for py in (ROOT / top).rglob("*.py"):
            rel = py.relative_to(ROOT / top).as_posix()
            assert f"{target}/{rel}" in names, f"{top}/{rel} is not in the wheel"
    info = f"bushframe-{bushframe.__version__}.dist-info"
    meta = wheel.read(f"{info}/METADATA").decode()
    assert f"\nVersion: {bushframe.__version__}\n" in meta
    eps = wheel.read(f"{info}/entry_points.txt").decode()
    assert "[bushframe.models]\nbushframe = bushframe.model_defs" in eps
    for group in ("[bushframe.elements]", "[bushframe.solvers]", "[console_scripts]"):
        assert group in eps


def test_the_sdist_holds_the_sources_of_the_wheel(dist):
    sdist = tarfile.open(_one(dist, f"bushframe-{bushframe.__version__}.tar.gz"))
    top = f"bushframe-{bushframe.__version__}"
    names = set(sdist.getnames())
    for n in MODEL_NAMES:
        assert f"{top}/model_defs/{n}.yaml" in names
    for f in DATA_FILES:
        assert f"{top}/examples/data/{f}" in names
    assert f"{top}/pyproject.toml" in names and f"{top}/README.md" in names


def test_the_repository_holds_one_copy_of_each_model_and_data_file():
    res = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True)
    if res.returncode != 0:
        pytest.skip("not a git checkout")
    shipped = {_digest((ROOT / "model_defs" / f"{n}.yaml").read_bytes()): f"model_defs/{n}.yaml" for n in MODEL_NAMES}
    shipped.update({_digest((ROOT / "examples" / "data" / f).read_bytes()): f"examples/data/{f}" for f in DATA_FILES})
    for rel in res.stdout.decode().split("\0"):
        path = ROOT / rel
        if rel and path.is_file() and not path.is_symlink():
            original = shipped.get(_digest(path.read_bytes()))
            assert original in (None, rel), f"{rel} duplicates {original}"


def test_the_version_is_written_once():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "bushframe.__version__"}
