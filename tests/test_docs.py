"""The documentation cannot drift from the code.

* the generated reference pages (model file, element catalogue, CLI) equal a
  fresh generation by ``scripts/gen_docs.py``;
* the impedance formulas of the catalogue equal the elements' ``impedance()``;
* the facts the hand-written pages state (exit codes, eq. 12, example files,
  commands) hold;
* ``mkdocs build --strict`` passes (slow: it imports mkdocs and griffe).
"""
from __future__ import annotations

import importlib
import importlib.util
import inspect
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_contract import BASELINE

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _gen():
    spec = importlib.util.spec_from_file_location("gen_docs", ROOT / "scripts" / "gen_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


gen = _gen()


@pytest.mark.parametrize("page", sorted(gen.PAGES))
def test_generated_page_is_current(page):
    fresh = gen.PAGES[page]()
    committed = (ROOT / page).read_text(encoding="utf-8")
    assert committed == fresh, f"{page} is stale: run `python scripts/gen_docs.py`"


def test_gen_docs_check_mode():
    assert gen.main(["--check"]) == 0


def test_unit_table_names_existing_schema_keys():
    from bushframe import schema

    models = {m.__name__: m for m in (schema.ModelFile, schema.ParameterModel, schema.SolverModel,
                                      schema.ExcitationModel)}
    for key in list(gen.UNITS) + list(gen.FALLBACK_DESCRIPTIONS):
        model, field = key.split(".")
        assert field in models[model].model_fields, f"scripts/gen_docs.py names {key}, which is gone"
    for name, model in models.items():
        for field in model.model_fields:
            assert f"{name}.{field}" in gen.UNITS, f"give {name}.{field} a unit in scripts/gen_docs.py UNITS"


def test_every_schema_key_is_documented():
    from bushframe import schema

    page = (DOCS / "reference" / "model-file.md").read_text(encoding="utf-8")
    for model in (schema.ModelFile, schema.ParameterModel, schema.SolverModel, schema.ExcitationModel):
        for field in model.model_fields:
            assert f"| `{field}` |" in page


@pytest.mark.parametrize("name", sorted(BASELINE))
def test_catalogue_impedance_formula_matches_the_element(name):
    """The LaTeX shown for each element is the formula its impedance() computes."""
    from bushframe.registry import registry

    cls = registry.get(name)
    assert gen.impedance_latex(name, cls), f"document the impedance of {name} in scripts/gen_docs.py"
    _, formula = gen.IMPEDANCE.get(name, (None, None))
    if formula is None:
        pytest.skip(f"{name}: formula shown but not machine-checked (checked by test_contract)")
    el = cls(name)
    s = 2j * np.pi * np.array([1.0, 12.0, 50.0])
    for _, params in BASELINE[name]:
        full = {sp.name: sp.default for sp in cls.parameters if sp.default is not None} | params
        p = {k: np.full(3, float(v)) for k, v in full.items()}
        np.testing.assert_allclose(np.broadcast_to(el.impedance(p, s), (3,)), formula(p, s),
                                   rtol=1e-12, atol=1e-300)


def test_cubic_spring_impedance_formula():
    from bushframe.registry import registry

    cls = registry.get("cubic_compliance_spring")
    (_, params), = BASELINE["cubic_compliance_spring"]
    p = {k: np.array([v]) for k, v in params.items()}
    Z = cls("w").impedance(p, np.array([2j * np.pi]))
    # C(p0) = 3.0e-11 m^5/N at the rest pressure of the baseline, A_c^2/C = 3.0e5 N/m (theory page)
    assert Z.real[0] == pytest.approx(3.0e5, rel=1e-3)


def test_exit_codes_on_the_cli_page():
    from bushframe import cli

    page = (DOCS / "cli.md").read_text(encoding="utf-8")
    table = dict(re.findall(r"^\| (\d+) \| (.+?) \|$", page, flags=re.M))
    codes = {getattr(cli, k) for k in dir(cli) if k.startswith("EXIT_") and isinstance(getattr(cli, k), int)}
    assert set(map(int, table)) == codes
    assert "bad input" in table[str(cli.EXIT_INPUT)]
    assert "converge" in table[str(cli.EXIT_NOT_CONVERGED)]
    assert "plugin" in table[str(cli.EXIT_PLUGIN)]
    assert "interrupted" in table[str(cli.EXIT_INTERRUPT)]


def test_commands_named_in_the_docs_exist():
    import typer

    from bushframe.cli import app

    commands = set(typer.main.get_command(app).commands)
    for page in DOCS.rglob("*.md"):
        text = page.read_text(encoding="utf-8")
        code = (re.findall(r"```(?:bash|console|sh)\n(.*?)```", text, flags=re.S)
                + re.findall(r"`([^`\n]+)`", text))
        code = [re.sub(r"#.*$", "", c, flags=re.M) for c in code]          # drop shell comments
        for cmd in re.findall(r"(?:^|\s|\$ )bushframe ([a-z]\w*)", "\n".join(code), flags=re.M):
            assert cmd in commands, f"{page.relative_to(ROOT)} mentions `bushframe {cmd}`"


def test_every_page_is_in_the_nav_and_every_nav_entry_exists():
    import yaml

    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))["nav"]

    def files(node):
        if isinstance(node, str):
            yield node
        elif isinstance(node, list):
            for n in node:
                yield from files(n)
        elif isinstance(node, dict):
            for v in node.values():
                yield from files(v)

    listed = set(files(nav))
    present = {str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md")}
    assert listed == present


def test_snippets_point_at_existing_files():
    for page in DOCS.rglob("*.md"):
        for path in re.findall(r'--8<-- "([^"]+)"', page.read_text(encoding="utf-8")):
            assert (ROOT / path).is_file(), f"{page.name} includes missing {path}"


def test_theory_eq12_is_the_assembled_model_II():
    """The theory page states that the assembled network of model II is eq. (12)."""
    from bushframe.model import load_model
    from bushframe.sweep import run

    f = np.array([1.0, 5.0, 12.0, 30.0, 50.0])
    res = run(load_model(ROOT / "model_defs" / "II.yaml"), [1e-4], f, "tf")
    kr, er, ar, Ax, Ac, kc, ec, ac, I, R = 1e6, 8e4, 0.25, 3e-3, 3e-3, 3e5, 1.5e4, 0.3, 1.2e7, 6e8
    s = 2j * np.pi * f
    c = I * Ac ** 2
    B = {1: 2 * kc * kr / c, 2: 2 * ec * kr / c, 3: 2 * kc * er / c, 4: 2 * ec * er / c,
         5: R / I * (kr + 2 * Ax ** 2 * kc / Ac ** 2), 6: 2 * R * Ax ** 2 * ec / c, 7: R * er / I,
         8: kr + 2 * Ax ** 2 * kc / Ac ** 2, 9: 2 * ec * Ax ** 2 / Ac ** 2, 10: er, 11: 2 * kc / c,
         12: 2 * ec / c, 13: R / I}
    num = (B[10] * s ** (2 + ar) + B[9] * s ** (2 + ac) + B[8] * s ** 2 + B[7] * s ** (1 + ar)
           + B[6] * s ** (1 + ac) + B[5] * s + B[4] * s ** (ac + ar) + B[3] * s ** ar + B[2] * s ** ac + B[1])
    den = s ** 2 + B[13] * s + B[12] * s ** ac + B[11]
    np.testing.assert_allclose(res.K, num / den, rtol=1e-10)


def test_model_file_example_validates():
    from bushframe.model import load_model

    page = (DOCS / "reference" / "model-file.md").read_text(encoding="utf-8")
    block = page.split("```yaml\n", 1)[1].split("```", 1)[0]
    assert block == (ROOT / "model_defs" / "II.yaml").read_text(encoding="utf-8")
    load_model(ROOT / "model_defs" / "II.yaml")


API_MODULES = ["bushframe.model", "bushframe.sweep", "bushframe.element", "bushframe.registry",
               "bushframe.parameters", "bushframe.data", "bushframe.testing", "bushframe.errors"]


def test_api_page_lists_the_modules():
    page = (DOCS / "reference" / "api.md").read_text(encoding="utf-8")
    assert sorted(re.findall(r"^::: (\S+)", page, flags=re.M)) == sorted(API_MODULES)


def _undocumented() -> list[str]:
    missing = []
    for name in API_MODULES:
        mod = importlib.import_module(name)
        for attr in getattr(mod, "__all__", []):
            obj = getattr(mod, attr)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                continue
            if not obj.__doc__:
                missing.append(f"{name}.{attr}")
            if inspect.isclass(obj):
                for k, v in vars(obj).items():
                    if k.startswith("_"):
                        continue
                    f = v.fget if isinstance(v, property) else getattr(v, "__func__", v)
                    if inspect.isfunction(f) and not f.__doc__:
                        missing.append(f"{name}.{attr}.{k}")
    return missing


def test_testing_module_is_fully_documented():
    assert [m for m in _undocumented() if m.startswith("bushframe.testing")] == []


def test_public_api_has_docstrings():
    missing = _undocumented()
    assert not missing, "no docstring: " + ", ".join(missing)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("mkdocs") is None, reason="mkdocs not installed (pip install -e '.[docs]')")
def test_mkdocs_build_strict(tmp_path):
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    assert (tmp_path / "site" / "reference" / "elements" / "index.html").is_file()
