"""bushframe works as an installed package: shipped models by name, the example data set, one version.

These tests read nothing of the repository but this folder (``tests/``): the
model files and the data set come from the installed package, so ``.ci/run``
also runs them from a folder outside the clone against the installed wheel.
Third-party model packages are installed the way ``test_solver_contract``
installs its tiny solver: a ``*.dist-info`` folder with the entry points on
``sys.path``, found by ``importlib.metadata`` as pip's installs are.
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.metadata as md
import json
import logging
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import bushframe
from bushframe import resources
from bushframe.cli import app
from bushframe.data import load_measured
from bushframe.errors import InputError
from bushframe.model import load_model
from bushframe.resources import builtin_models_dir, example_data_dir, resolve_data
from bushframe.study import MODEL_NAMES, find_models_dir

TINY = Path(__file__).resolve().parent / "plugins" / "bushframe-tinymodels"
DATA_NAME = "measured_dynamic_stiffness.csv"


def _cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _table(output: str) -> dict[str, tuple[str, str]]:
    """Rows of a rich table as printed: first column -> (second column, third column), wrapped cells joined."""
    rows: dict[str, list[list[str]]] = {}
    current = None
    for line in output.splitlines():
        if not line.startswith("│"):
            continue
        cells = [c.strip() for c in line.split("│")[1:-1]]
        if cells[0]:
            current = cells[0]
            rows[current] = [[c] for c in cells[1:]]
        elif current is not None:
            for col, c in zip(rows[current], cells[1:]):
                col.append(c)
    return {k: tuple(" ".join(x for x in col if x) for col in v) for k, v in rows.items()}


def _file_sentence(path: Path) -> str:
    import yaml

    return " ".join(yaml.safe_load(path.read_text(encoding="utf-8"))["description"].split())


@pytest.fixture
def empty_folder(tmp_path, monkeypatch):
    """The current folder is an empty one (as for a user who installed the wheel)."""
    here = tmp_path / "work"
    here.mkdir()
    monkeypatch.chdir(here)
    return here


def _install_dist(site: Path, name: str, entry_points: dict[str, str], packages: dict[str, Path] | None = None):
    """Make ``name`` an installed distribution in ``site``: dist-info with its entry points, and its packages."""
    dist = site / f"{name.replace('-', '_')}-0.1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1.0\n")
    (dist / "entry_points.txt").write_text("[bushframe.models]\n" + "".join(f"{k} = {v}\n"
                                                                           for k, v in entry_points.items()))
    for pkg, src in (packages or {}).items():
        shutil.copytree(src, site / pkg)


@pytest.fixture
def site(tmp_path, monkeypatch):
    """A site folder on sys.path for test distributions; the model lookup rescanned before and after."""
    folder = tmp_path / "site"
    folder.mkdir()
    monkeypatch.syspath_prepend(str(folder))
    importlib.invalidate_caches()
    resources.refresh()
    yield folder
    resources.refresh()


@pytest.fixture
def tinymodels(site):
    """``bushframe-tinymodels`` (tests/plugins) installed: it ships the model ``rubber-only``."""
    meta = tomllib.loads((TINY / "pyproject.toml").read_text())["project"]
    _install_dist(site, meta["name"], meta["entry-points"]["bushframe.models"],
                  {"bushframe_tinymodels": TINY / "bushframe_tinymodels"})
    importlib.invalidate_caches()
    resources.refresh()
    return site


# ---------------------------------------------------------------------------
# the version
# ---------------------------------------------------------------------------

def test_version_has_one_source():
    """``bushframe --version``, the installed metadata and ``bushframe.__version__`` agree."""
    assert bushframe.__version__ == md.version("bushframe")
    res = _cli("--version")
    assert res.exit_code == 0 and res.output.strip() == f"bushframe {bushframe.__version__}"


def test_run_json_and_fit_json_record_the_version(empty_folder):
    res = _cli("run", "II", "--amplitudes", "0.1", "--freqs", "5,10,20", "--no-plot", "--out", "run", "-q")
    assert res.exit_code == 0, res.output
    run = json.loads((empty_folder / "run" / "run.json").read_text())
    assert run["bushframe_version"] == bushframe.__version__
    res = _cli("fit", "II", "--data", DATA_NAME, "--per-amplitude", "--amplitudes", "0.1", "--max-nfev", "3",
               "--no-plot", "--out", "fit", "-q")
    assert res.exit_code in (0, 3), res.output   # 3: stopped on --max-nfev, written all the same
    fit = json.loads((empty_folder / "fit" / "fit.json").read_text())
    assert fit["bushframe_version"] == bushframe.__version__


# ---------------------------------------------------------------------------
# shipped models by name
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["IV-1", "IV-1.yaml"])
def test_a_bare_name_is_the_shipped_model(empty_folder, name, caplog):
    shipped = builtin_models_dir() / "IV-1.yaml"
    with caplog.at_level(logging.INFO, logger="bushframe"):
        m = load_model(name)
    assert Path(m.path) == shipped and m.name == "IV-1"
    assert m.sha256 == hashlib.sha256(shipped.read_bytes()).hexdigest()
    assert m.source.shipped.distribution == "bushframe" and m.source.shadowed is None
    assert "the shipped model IV-1 of bushframe" in m.source.note and str(shipped) in m.source.note
    assert m.source.note in caplog.text
    assert m.copy().source is m.source


def test_a_file_here_wins_and_the_note_says_which(empty_folder):
    shipped = builtin_models_dir() / "IV-1.yaml"
    text = shipped.read_text(encoding="utf-8")
    assert "mu_c:    {value: 4.0 N," in text
    (empty_folder / "IV-1.yaml").write_text(text.replace("mu_c:    {value: 4.0 N,", "mu_c:    {value: 6.0 N,"))
    for name in ("IV-1", "IV-1.yaml"):
        m = load_model(name)
        assert m.parameters["mu_c"].value == 6.0 and Path(m.path).resolve() == empty_folder / "IV-1.yaml"
        assert m.source.shipped is None and m.source.shadowed.path == shipped
        assert "using the file in the current folder" in m.source.note and str(shipped) in m.source.note
    assert load_model(shipped).parameters["mu_c"].value == 4.0
    # a file named exactly as given wins too
    text = (builtin_models_dir() / "II.yaml").read_text()
    (empty_folder / "II").write_text(text.replace("name: II", "name: II-here"))
    assert load_model("II").name == "II-here"


def test_an_unknown_name_lists_the_shipped_models(empty_folder):
    with pytest.raises(InputError) as exc:
        load_model("IV-3")
    assert exc.value.file == "IV-3"
    assert all(n in exc.value.hint for n in MODEL_NAMES) and "did you mean" in exc.value.hint


def test_a_path_with_a_folder_is_never_looked_up(empty_folder):
    with pytest.raises(InputError) as exc:
        load_model("nowhere/IV-1.yaml")
    assert "cannot read model file" in str(exc.value)


def test_cli_says_which_file_it_used(empty_folder):
    args = ("--method", "tf", "--amplitudes", "0.1", "--freqs", "5,10", "--no-plot")
    res = _cli("run", "IV-1", *args, "--out", "a")
    assert res.exit_code == 0, res.output
    assert "note: IV-1: no such file in the current folder; using the shipped model IV-1 of bushframe" in res.output
    run = json.loads((empty_folder / "a" / "run.json").read_text())
    assert Path(run["model"]["file"]) == builtin_models_dir() / "IV-1.yaml"
    shutil.copy(builtin_models_dir() / "IV-1.yaml", empty_folder / "IV-1.yaml")
    res = _cli("run", "IV-1", *args, "--out", "b")
    assert res.exit_code == 0 and "IV-1: using the file in the current folder" in res.output, res.output
    res = _cli("validate", "IV-2")
    assert res.exit_code == 0 and "shipped model IV-2" in res.output and "is valid" in res.output
    assert "note:" not in _cli("run", "IV-1", *args, "--out", "c", "-q").output


def test_models_lists_the_shipped_models_with_their_descriptions():
    res = _cli("models")
    assert res.exit_code == 0, res.output
    rows = _table(res.output)
    assert set(MODEL_NAMES) <= set(rows)
    assert rows["IV-2"][0] == "As IV-1 with a quasi-linear pumping area A_x(x_a), a table over peak-to-peak amplitude."
    assert rows["II"][0] == ("New quasi-linear model (paper section 4, Fig. 2): fractionally damped pumping chamber "
                             "walls (k_c, eta_c, alpha_c behind the piston area A_c), linear inertia track, "
                             "fractional rubber damping.")
    for name in MODEL_NAMES:
        desc, origin = rows[name]
        assert origin == "bushframe" and desc and _file_sentence(builtin_models_dir() / f"{name}.yaml").startswith(desc)
    assert f"example data set: {DATA_NAME}" in res.output
    quiet = _cli("models", "-q")
    assert quiet.exit_code == 0 and set(MODEL_NAMES) <= set(quiet.output.split())


# ---------------------------------------------------------------------------
# models of a third-party package (entry-point group bushframe.models)
# ---------------------------------------------------------------------------

def test_a_third_party_package_ships_models_by_name(tinymodels, empty_folder):
    rows = _table(_cli("models").output)
    assert rows["rubber-only"][1] == "bushframe-tinymodels (tinymodels)"
    assert rows["rubber-only"][0].startswith("Rubber path alone (test model)")
    assert set(MODEL_NAMES) <= set(rows)                       # bushframe's own are still there
    m = load_model("rubber-only")
    assert m.source.shipped.distribution == "bushframe-tinymodels"
    assert Path(m.path) == tinymodels / "bushframe_tinymodels" / "models" / "rubber-only.yaml"
    # and it runs: K = k_r + eta_r (j w)^alpha_r, the closed form of a spring beside a fractional damper
    from bushframe.sweep import run

    f = np.array([1.0, 7.0, 40.0])
    res = run(m, [1e-4], f, method="tf")
    k, eta, alpha = 800e3, 6.0e4, 0.3
    np.testing.assert_allclose(res.K, k + eta * (2j * np.pi * f) ** alpha, rtol=1e-12)
    res = _cli("run", "rubber-only", "--amplitudes", "0.1", "--freqs", "5", "--no-plot", "--out", "o")
    assert res.exit_code == 0 and "the shipped model rubber-only of bushframe-tinymodels (tinymodels)" in res.output


def test_a_name_shipped_twice_is_refused_naming_both(site, empty_folder, tmp_path):
    pkg = tmp_path / "src" / "clash_models"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    shutil.copy(builtin_models_dir() / "IV-1.yaml", pkg / "IV-1.yaml")
    _install_dist(site, "bushframe-clash", {"clash": "clash_models"}, {"clash_models": pkg})
    importlib.invalidate_caches()
    resources.refresh()
    with pytest.raises(InputError) as exc:
        load_model("IV-1")
    assert "bushframe-clash" in str(exc.value) and str(builtin_models_dir() / "IV-1.yaml") in str(exc.value)
    assert load_model(builtin_models_dir() / "IV-1.yaml").name == "IV-1"   # a path still works
    assert load_model("IV-2").name == "IV-2"


def test_a_broken_collection_is_listed_and_the_others_work(site, empty_folder):
    _install_dist(site, "bushframe-broken", {"broken": "no_such_package_here"})
    importlib.invalidate_caches()
    resources.refresh()
    res = _cli("models")
    assert res.exit_code == 4
    assert "cannot be read" in res.output and "no_such_package_here" in res.output and "IV-1" in res.output
    assert load_model("IV-1").name == "IV-1"
    with pytest.raises(InputError) as exc:
        load_model("IV-9")
    assert "no_such_package_here" in exc.value.hint


# ---------------------------------------------------------------------------
# the study and the example data set
# ---------------------------------------------------------------------------

def test_the_study_finds_the_shipped_models(tmp_path):
    folder = find_models_dir()
    assert folder == builtin_models_dir()
    for name in MODEL_NAMES:
        assert load_model(folder / f"{name}.yaml").sha256 == load_model(name).sha256
    with pytest.raises(InputError) as exc:
        find_models_dir(tmp_path)
    assert "IV-1.yaml" in str(exc.value)


def test_the_example_data_set_is_shipped(empty_folder):
    found = resolve_data(DATA_NAME)
    assert found.path == example_data_dir() / DATA_NAME
    assert f"the shipped example data set {DATA_NAME} of bushframe" in found.note
    data = load_measured(found.path)
    assert len(data) == 200 and data.K0 == pytest.approx(1.2e6)     # the sidecar ships next to it
    assert resolve_data("measured_dynamic_stiffness").path == found.path
    assert resolve_data("elsewhere/" + DATA_NAME).path == Path("elsewhere") / DATA_NAME
    (empty_folder / DATA_NAME).write_text("x")
    mine = resolve_data(DATA_NAME)
    assert mine.path == Path(DATA_NAME) and "using the file in the current folder" in mine.note


def test_source_tree_fallback_when_the_data_packages_cannot_be_imported(monkeypatch):
    """A stale editable install (made before bushframe.model_defs existed) still finds the repository's files."""
    source = Path(resources.__file__).resolve().parents[1] / "model_defs"
    if not source.is_dir():
        pytest.skip("not a source tree (installed from a wheel): there is no repository folder to fall back to")
    real = importlib.resources.files

    def files(package):
        if package in (resources.BUILTIN_MODELS_PACKAGE, resources.EXAMPLE_DATA_PACKAGE):
            raise ModuleNotFoundError(package)
        return real(package)

    monkeypatch.setattr(importlib.resources, "files", files)
    assert builtin_models_dir() == source
    assert example_data_dir() == source.parent / "examples" / "data"
