"""Rig exports in: headers with units, lines above the table, --columns, .xlsx, --amplitude, --k0.

The issue's "must show": a rig-style CSV and an .xlsx (two header lines above
the table, headers `Frequency [Hz]`, `Amplitude p-p [mm]`, `|K*| [N/mm]`,
`Phase [deg]`, or K' [N/m], K'' [N/m]) fitted with model II per amplitude
give the parameters of the shipped measured_dynamic_stiffness.csv.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe.cli import app
from bushframe.data import SYNONYMS, load_measured
from bushframe.errors import InputError
from bushframe.fit import fit
from bushframe.model import load_model

from conftest import DATA_CSV, MODEL_DEFS, needs_clone

import openpyxl  # a declared dependency: its absence is a broken install, not a skip

REFERENCE = load_measured(DATA_CSV)
PREAMBLE = [["Test rig: MTS 831 elastomer, bench 2"], ["Specimen: hydraulic bushing HB-7", "2026-11-02"]]
POLAR_HEADER = ["Frequency [Hz]", "Amplitude p-p [mm]", "|K*| [N/mm]", "Phase [deg]", "Temperature [°C]"]
RECT_HEADER = ["Frequency [Hz]", "Amplitude p-p [mm]", "K' [N/m]", "K'' [N/m]"]


def _text(v) -> str:
    return v if isinstance(v, str) else f"{v:.15g}"


def polar_rows():
    d = REFERENCE
    return [[f, a * 1e3, m, p, 23.0] for f, a, m, p in
            zip(d.frequency_hz, d.amplitude_pp_m, d.magnitude_n_per_mm, d.loss_angle_deg)]


def rect_rows():
    d = REFERENCE
    return [[f, a * 1e3, k.real, k.imag] for f, a, k in zip(d.frequency_hz, d.amplitude_pp_m, d.K)]


def write_csv(path, header, rows, preamble=PREAMBLE):
    lines = [",".join(_text(c) for c in r) for r in [*preamble, header, *rows]]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_xlsx(path, header, rows, preamble=PREAMBLE, sheet="Results", first_sheet=None):
    book = openpyxl.Workbook()
    ws = book.active
    if first_sheet is not None:
        ws.title = first_sheet
        ws.append(["notes only"])
        ws = book.create_sheet(sheet)
    else:
        ws.title = sheet
    for r in [*preamble, header, *rows]:
        ws.append(list(r))
    book.save(path)
    return path


@pytest.fixture(scope="module")
def rig_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("rig")
    return {"csv-polar": write_csv(d / "rig_polar.csv", POLAR_HEADER, polar_rows()),
            "csv-rect": write_csv(d / "rig_rect.csv", RECT_HEADER, rect_rows()),
            "xlsx-polar": write_xlsx(d / "rig_polar.xlsx", POLAR_HEADER, polar_rows()),
            "xlsx-rect": write_xlsx(d / "rig_rect.xlsx", RECT_HEADER, rect_rows())}


@pytest.mark.parametrize("kind", ["csv-polar", "csv-rect", "xlsx-polar", "xlsx-rect"])
def test_rig_file_reads_as_the_shipped_data(rig_files, kind):
    data = load_measured(rig_files[kind])
    assert len(data) == len(REFERENCE) == 200
    np.testing.assert_allclose(data.amplitude_pp_m, REFERENCE.amplitude_pp_m, rtol=1e-14)
    np.testing.assert_allclose(data.frequency_hz, REFERENCE.frequency_hz, rtol=1e-14)
    np.testing.assert_allclose(data.K, REFERENCE.K, rtol=1e-12)
    assert data.K0 is None                    # the rig files give none


def _per_amplitude_ii(data):
    model = load_model(MODEL_DEFS / "II.yaml")
    res = fit(model, data, per_amplitude=True, method="tf", vary=["k_r", "eta_r", "alpha_r", "eta_c", "alpha_c"],
              max_nfev=40, K0=1.2e6)
    return {a: r.values for a, r in res.results.items()}


@pytest.fixture(scope="module")
def reference_fit():
    return _per_amplitude_ii(REFERENCE)


@pytest.mark.parametrize("kind", ["csv-polar", "xlsx-rect"])
def test_rig_file_fits_model_ii_like_the_shipped_data(rig_files, reference_fit, kind):
    got = _per_amplitude_ii(load_measured(rig_files[kind]))
    assert sorted(got) == sorted(reference_fit) == pytest.approx([1e-4, 5e-4, 1e-3, 2e-3])
    # a parameter pinned at a bound (k_r at 2 mm: 2e-5 N/m, where eta_r carries the stiffness) is fixed only
    # to rounding: it is compared on the scale it takes at the other amplitudes (1e-9 of it), the rest to 1e-6
    scale = {name: max(abs(values[name]) for values in reference_fit.values())
             for name in next(iter(reference_fit.values()))}
    for a, values in reference_fit.items():
        assert values["k_r"] != pytest.approx(1e6, rel=1e-3)           # the fit moved off the start value
        for name, v in values.items():
            assert got[a][name] == pytest.approx(v, rel=1e-6, abs=1e-9 * scale[name]), (a, name)


# --- headers ------------------------------------------------------------------------

def one_row_csv(tmp_path, header, row, name="d.csv", preamble=()):
    return write_csv(tmp_path / name, header, [row], preamble=preamble)


@pytest.mark.parametrize("header, row, expect", [
    (["f / Hz", "Amplitude (mm p-p)", "Dynamic stiffness (kN/mm)", "Loss angle (rad)"], [10, 0.5, 1.2, 0.1],
     (0.5e-3, 10.0, 1.2e6 * np.exp(0.1j))),
    (["Freq [Hz]", "Displacement 0-p [mm]", "|K| [N/m]", "phi [°]"], [5, 0.25, 1e6, 30],
     (0.5e-3, 5.0, 1e6 * np.exp(1j * math.radians(30)))),
    (["Frequency [kHz]", "Amplitude peak-to-peak [um]", "Re(K) [N/mm]", "Im(K) [N/mm]"], [0.02, 100, 1000, 50],
     (1e-4, 20.0, 1e6 + 5e4j)),
])
def test_synonyms_units_and_peak_amplitudes(tmp_path, header, row, expect):
    data = load_measured(one_row_csv(tmp_path, header, row))
    a, f, K = expect
    assert data.amplitude_pp_m[0] == pytest.approx(a, rel=1e-12)       # a peak (0-p) amplitude is doubled
    assert data.frequency_hz[0] == pytest.approx(f, rel=1e-12)
    assert data.K[0] == pytest.approx(K, rel=1e-12)


def test_documented_synonyms_are_all_recognised(tmp_path):
    from bushframe.data.columns import classify_header

    units = {"frequency": "Hz", "amplitude": "mm", "magnitude": "N/mm", "angle": "deg", "storage": "N/m",
             "loss": "N/m"}
    for quantity, names in SYNONYMS.items():
        for name in names:
            text = f"{name} p-p [mm]" if quantity == "amplitude" else f"{name} [{units[quantity]}]"
            h = classify_header(text)
            assert (h.quantity, h.problem) == (quantity, None), text


def raises(path, *fragments, **kwargs):
    with pytest.raises(InputError) as info:
        load_measured(path, **kwargs)
    text = str(info.value)
    for fragment in fragments:
        assert fragment in text, (fragment, text)
    return info.value


def test_ambiguous_header_lists_the_candidates(tmp_path):
    path = one_row_csv(tmp_path, ["Frequency [Hz]", "Amplitude p-p [mm]", "|K*| [N/mm]", "Dynamic stiffness [N/mm]",
                                  "Phase [deg]"], [1, 0.1, 1000, 1000, 3], preamble=PREAMBLE)
    err = raises(path, "could be any of", "column 3 '|K*| [N/mm]'", "column 4 'Dynamic stiffness [N/mm]'")
    assert err.line == 3 and "--columns magnitude=" in err.hint
    data = load_measured(path, columns="magnitude=|K*| [N/mm]")
    assert data.K[0] == pytest.approx(1e6 * np.exp(1j * math.radians(3)))


@pytest.mark.parametrize("header, fragments, hint", [
    (["Frequency", "Amplitude p-p [mm]", "|K*| [N/mm]", "Phase [deg]"],
     ("column 1 'Frequency'", "gives no unit"), "Frequency [Hz]"),
    (["Frequency [Hz]", "Amplitude [mm]", "|K*| [N/mm]", "Phase [deg]"],
     ("column 2 'Amplitude [mm]'", "peak-to-peak or peak"), "amplitude_peak"),
    (["Frequency [Hz]", "Amplitude p-p [mm]", "|K*| [N]", "Phase [deg]"],
     ("missing column", "the magnitude |K*|", "'N' (dimension"), "--columns"),
    (["Frequency [rad/s]", "Amplitude p-p [mm]", "|K*| [N/mm]", "Phase [deg]"],
     ("missing column", "angular frequency"), "--columns"),
    (["Frequency [Hz]", "Amplitude rms [mm]", "|K*| [N/mm]", "Phase [deg]"],
     ("missing column", "RMS amplitude"), "--amplitude"),
])
def test_unreadable_headers_name_the_column_and_the_fix(tmp_path, header, fragments, hint):
    err = raises(one_row_csv(tmp_path, header, [1, 0.1, 1000, 3]), *fragments)
    assert err.line == 1 and hint in str(err)


def test_bad_value_names_row_and_column(tmp_path):
    path = write_csv(tmp_path / "d.csv", POLAR_HEADER, [[1, 0.1, 1000, 3, 20], [2, 0.1, "n/a", 4, 20]])
    err = raises(path, "non-numeric value 'n/a' in column 3 '|K*| [N/mm]'")
    assert (err.line, err.column) == (5, 3)
    book = write_xlsx(tmp_path / "d.xlsx", POLAR_HEADER, [[1, 0.1, 1000, 3, 20], [2, 0.1, "n/a", 4, 20]])
    err = raises(book, "column C '|K*| [N/mm]'", "sheet 'Results', cell C5")
    assert (err.file, err.line, err.column) == (str(book), 5, 3)


# --- mappings, sidecar, sheets, --amplitude, K0 ---------------------------------------

def test_columns_mapping_and_its_errors(tmp_path):
    path = one_row_csv(tmp_path, ["Freq", "Stroke", "Kdyn", "Lag"], [4, 0.2, 1.5, 10])
    mapping = "frequency=Freq [Hz],amplitude=Stroke [mm],magnitude=Kdyn [kN/mm],angle=Lag [deg]"
    data = load_measured(path, columns=mapping)
    assert data.amplitude_pp_m[0] == pytest.approx(0.2e-3)             # 'amplitude' is peak-to-peak
    assert data.K[0] == pytest.approx(1.5e6 * np.exp(1j * math.radians(10)))
    assert load_measured(path, columns=mapping.replace("amplitude=", "amplitude_peak=")).amplitude_pp_m[0] == \
        pytest.approx(0.4e-3)
    err = raises(path, "no such column", "'Frek [Hz]'", columns=mapping.replace("Freq [Hz]", "Frek [Hz]"))
    assert "did you mean 'Freq'" in err.hint
    raises(path, "unknown column key 'frequenzy'", "did you mean 'frequency'",
           columns=mapping.replace("frequency=", "frequenzy="))
    raises(path, "gives no unit", columns=mapping.replace("Lag [deg]", "Lag"))


def test_sidecar_columns_amplitude_and_sheet(tmp_path):
    book = write_xlsx(tmp_path / "one.xlsx", ["Freq", "Kdyn [N/mm]", "Phase [deg]"], [[2, 1000, 3], [4, 1100, 5]],
                      first_sheet="Notes", sheet="Data")
    raises(book, "missing column")                                     # the first sheet holds no table
    (tmp_path / "one.meta.yaml").write_text("sheet: Data\namplitude: 0.5 mm\nK0: 1200 N/mm\n"
                                            "columns:\n  frequency: Freq [Hz]\n  magnitude: Kdyn [N/mm]\n")
    data = load_measured(book)
    assert data.amplitude_pp_m.tolist() == pytest.approx([0.5e-3, 0.5e-3])
    assert data.frequency_hz.tolist() == [2.0, 4.0] and data.K0 == pytest.approx(1.2e6)
    assert load_measured(book, amplitude="1mm").amplitude_pp_m[0] == pytest.approx(1e-3)
    assert load_measured(book, amplitude=1e-3).amplitude_pp_m[0] == pytest.approx(1e-3)     # Python: SI
    err = raises(book, "no sheet 'Dta'", sheet="Dta")
    assert "'Data'" in err.hint
    raises(book, "--amplitude '0.5' has no unit", amplitude="0.5")
    (tmp_path / "one.meta.yaml").write_text("sheet: Data\namplitude: 0.5\ncolumns:\n  frequency: Freq [Hz]\n")
    err = raises(book, "amplitude 0.5 has no unit")
    assert (err.file, err.line) == (str(tmp_path / "one.meta.yaml"), 2) and "0.5mm" in err.hint


def test_amplitude_option_beside_an_amplitude_column_is_refused(tmp_path):
    path = one_row_csv(tmp_path, POLAR_HEADER[:4], [1, 0.1, 1000, 3])
    raises(path, "given by --amplitude", "column 2 'Amplitude p-p [mm]'", amplitude="0.5mm")


RUNNER = CliRunner()


def test_fit_command_reads_a_rig_file_and_says_which_k0(tmp_path, rig_files):
    args = ["fit", "II", "--data", str(rig_files["xlsx-polar"]), "--method", "tf", "--vary", "k_r",
            "--amplitudes", "0.5", "--no-plot", "--out", str(tmp_path / "f")]
    res = RUNNER.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "K0 = 1e+06 N/m (the start model's K(0); no K0 was given" in res.output
    res = RUNNER.invoke(app, args + ["--k0", "1200 N/mm"])
    assert res.exit_code == 0, res.output
    assert "K0 = 1.2e+06 N/m (--k0)" in res.output
    assert json.loads((tmp_path / "f" / "fit.json").read_text())["K0_n_per_m"] == 1.2e6


def test_plot_command_prints_the_rms_error_with_its_k0(tmp_path, rig_files):
    res = RUNNER.invoke(app, ["plot", str(DATA_CSV), "--data", str(rig_files["csv-rect"]), "--out",
                              str(tmp_path / "p.png")])
    assert res.exit_code == 0, res.output
    assert "RMS error not printed: no K0 was given" in res.output
    res = RUNNER.invoke(app, ["plot", str(DATA_CSV), "--data", str(rig_files["csv-rect"]), "--k0", "1.2e6",
                              "--out", str(tmp_path / "p.png")])
    assert res.exit_code == 0, res.output
    assert "0.1 mm 0.00 % (50 points)" in res.output and "(--k0)" in res.output


@needs_clone
def test_data_files_page_documents_every_synonym_and_word():
    from pathlib import Path

    from bushframe.data import COLUMN_KEYS, PEAK_TO_PEAK_WORDS, PEAK_WORDS, SIDECAR_KEYS

    page = (Path(__file__).resolve().parents[1] / "docs" / "reference" / "data-files.md").read_text(encoding="utf-8")
    for names in SYNONYMS.values():
        for name in names:
            assert f"`{name.replace('|', chr(92) + '|')}`" in page, name
    for word in (*PEAK_TO_PEAK_WORDS, *PEAK_WORDS, *COLUMN_KEYS):
        assert f"`{word}" in page, word
    for key in SIDECAR_KEYS:
        assert f"\n{key}: " in page, key
