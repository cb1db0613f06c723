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


def _cubic_spring_formula(p, s):
    """``A_c^2 / C(p0)`` with ``V_c(p0) = V_c0``: p0 the real root of the cubic volume law (numpy roots)."""
    out = []
    for i in range(len(p["A_c"])):
        roots = np.roots([p["beta_C3"][i], p["beta_C2"][i], p["beta_C1"][i], p["beta_C0"][i] - p["V_c0"][i]])
        p0 = roots[np.argmin(np.abs(roots.imag))].real
        C = 3 * p["beta_C3"][i] * p0 ** 2 + 2 * p["beta_C2"][i] * p0 + p["beta_C1"][i]
        out.append(p["A_c"][i] ** 2 / C)
    return np.array(out) + 0 * s


#: Formulas the catalogue shows but scripts/gen_docs.py cannot evaluate from ``(p, s)`` alone.
LOCAL_FORMULAS = {"cubic_compliance_spring": _cubic_spring_formula}


@pytest.mark.parametrize("name", sorted(BASELINE))
def test_catalogue_impedance_formula_matches_the_element(name):
    """The LaTeX shown for each element is the formula its impedance() computes (for the transformer:
    the law the assembled network applies)."""
    from bushframe.registry import registry

    cls = registry.get(name)
    assert gen.impedance_latex(name, cls), f"document the impedance of {name} in scripts/gen_docs.py"
    if cls.role == "transformer":
        _check_transformer_formula(name)
        return
    _, formula = gen.IMPEDANCE.get(name, (None, None))
    formula = formula or LOCAL_FORMULAS.get(name)
    assert formula is not None, f"{name}: give the catalogue formula a machine check (here or in gen_docs.py)"
    el = cls(name)
    s = 2j * np.pi * np.array([1.0, 12.0, 50.0])
    for _, params in BASELINE[name]:
        full = {sp.name: sp.default for sp in cls.parameters if sp.default is not None} | params
        p = {k: np.full(3, float(v)) for k, v in full.items()}
        np.testing.assert_allclose(np.broadcast_to(el.impedance(p, s), (3,)), formula(p, s),
                                   rtol=1e-12, atol=1e-300)


def _check_transformer_formula(name):
    """``Q = A s (U_a - U_b)``, ``F = A (P_a - P_b)``: a model file with the sleeve driving the element into a
    chamber that a resistance R and a compliance C close has ``K = A^2 R s / (1 + R C s)``, with either
    orientation of the hydraulic port."""
    from bushframe.model import Model
    from bushframe.schema import network_from_data
    from bushframe.sweep import run
    from bushframe.yamlio import load_yaml

    (_, params), = BASELINE[name]
    A, R, C = params["A"], 2.0e9, 1.0e-11
    f = np.array([1.0, 8.0, 50.0])
    s = 2j * np.pi * f
    for hyd in ("[c, ground]", "[ground, c]"):
        text = (f"bushframe: 1\nname: transformer\nnetwork:\n"
                f"  - {{name: t, type: {name}, mechanical: [sleeve, ground], hydraulic: {hyd}, A: {A!r}}}\n"
                f"  - {{name: r, type: resistor, between: [c, ground], R: {R!r}}}\n"
                f"  - {{name: k, type: compliance, between: [c, ground], C: {C!r}}}\n"
                "excitation: {node: sleeve}\n")
        data, loc = load_yaml("transformer.yaml", text=text)
        K = run(Model(network_from_data(data, loc), "transformer.yaml"), [1e-4], f, "tf").K
        np.testing.assert_allclose(K, A ** 2 * R * s / (1 + R * C * s), rtol=1e-12)


def test_cubic_spring_impedance_formula():
    from bushframe.registry import registry

    cls = registry.get("cubic_compliance_spring")
    (_, params), = BASELINE["cubic_compliance_spring"]
    p = {k: np.array([v]) for k, v in params.items()}
    Z = cls("w").impedance(p, np.array([2j * np.pi]))
    # C(p0) = 3.0e-11 m^5/N at the rest pressure of the baseline, A_c^2/C = 3.0e5 N/m (theory page)
    assert Z.real[0] == pytest.approx(3.0e5, rel=1e-3)
    assert _cubic_spring_formula(p, 0.0)[0] == pytest.approx(3.0e5, rel=1e-3)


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
