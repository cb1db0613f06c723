"""Tests of bushframe.data."""
import math
from pathlib import Path

import numpy as np
import pytest

from bushframe.data import ENGINEERING_COLUMNS, MeasuredData, load_measured, write_measured_csv
from bushframe.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "data" / "measured_dynamic_stiffness.csv"
# CI lays shared/ beside the clone; the development machines have it at /work/shared
SHARED = next((p for p in (Path(__file__).resolve().parents[2] / "shared/data/measured_dynamic_stiffness.csv",
                            Path("/work/shared/data/measured_dynamic_stiffness.csv")) if p.exists()),
              Path("/work/shared/data/measured_dynamic_stiffness.csv"))
ENG_HEADER = ",".join(ENGINEERING_COLUMNS)


def write(tmp_path, text, name="data.csv"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def raises_at(path, line, *fragments, **kwargs):
    """Load ``path``, expect an InputError at ``line`` naming every fragment."""
    with pytest.raises(InputError) as info:
        load_measured(path, **kwargs)
    err = info.value
    assert err.file == str(path)
    assert err.line == line
    text = str(err)
    for fragment in fragments:
        assert fragment in text, (fragment, text)
    return err


# --- the shipped example -------------------------------------------------------------

def test_shipped_example():
    data = load_measured(EXAMPLE)
    assert len(data) == 200
    assert data.amplitudes() == pytest.approx([0.1e-3, 0.5e-3, 1.0e-3, 2.0e-3], rel=1e-12)
    assert data.K0 == 1.2e6
    assert data.skipped == 0
    assert "synthetic" in data.provenance.lower() and "0.5 %" in data.provenance
    first = data.at_amplitude(0.1e-3)
    assert len(first) == 50 and first.frequency_hz[0] == 1.0
    assert abs(first.K[0]) == pytest.approx(1332.48 * 1e3, rel=1e-12)
    assert math.degrees(np.angle(first.K[0])) == pytest.approx(3.472, rel=1e-12)
    assert first.magnitude_n_per_mm[0] == pytest.approx(1332.48)
    assert first.loss_angle_deg[0] == pytest.approx(3.472)
    for a in data.amplitudes():
        assert len(data.at_amplitude(a)) == 50


@pytest.mark.skipif(not SHARED.exists(), reason="shared data not present")
def test_shipped_csv_is_unchanged_copy():
    assert EXAMPLE.read_bytes() == SHARED.read_bytes()


def test_shipped_readme_cites_provenance():
    text = (EXAMPLE.parent / "README.md").read_text(encoding="utf-8").lower()
    for fragment in ("synthetic", "not", "0.5 %", "1.2e6 n/m", "measured_dynamic_stiffness.meta.yaml"):
        assert fragment in text


# --- accepted formats ----------------------------------------------------------------

def test_engineering_format(tmp_path):
    path = write(tmp_path, f"{ENG_HEADER}\n0.5,2.0,1000,10\n0.1,1.0,1332.48,3.472\n")
    data = load_measured(path)
    assert data.amplitude_pp_m == pytest.approx([0.5e-3, 0.1e-3])
    assert data.frequency_hz == pytest.approx([2.0, 1.0])
    assert data.K[0] == pytest.approx(1e6 * np.exp(1j * np.radians(10.0)))
    assert data.K0 is None and data.source == str(path) and data.provenance is None


@pytest.mark.parametrize("angle_col, angle", [("loss_angle_rad", 0.1), ("loss_angle_deg", 5.0)])
def test_si_format(tmp_path, angle_col, angle):
    path = write(tmp_path, "amplitude_pp_m,frequency_hz,stiffness_magnitude_n_per_m,"
                           f"{angle_col}\n1e-4,3,1.5e6,{angle}\n")
    data = load_measured(path)
    rad = angle if angle_col.endswith("rad") else math.radians(angle)
    assert data.amplitude_pp_m[0] == pytest.approx(1e-4)
    assert data.K[0] == pytest.approx(1.5e6 * np.exp(1j * rad))


def test_real_imag_format_with_model_and_converged(tmp_path):
    path = write(tmp_path, (
        "model,amplitude_pp_m,frequency_hz,k_real_n_per_m,k_imag_n_per_m,converged,extra\n"
        "IV-1,1e-4,1,1.0e6,5.0e4,true,x\n"
        "IV-1,1e-4,2,,,false,x\n"
        "IV-1,1e-4,3,1.1e6,6.0e4,,x\n"
        "IV-1,1e-4,4,1.2e6,7.0e4,True,x\n"))
    data = load_measured(path)
    assert len(data) == 2 and data.skipped == 2
    assert data.K == pytest.approx([1.0e6 + 5.0e4j, 1.2e6 + 7.0e4j])
    assert data.frequency_hz == pytest.approx([1.0, 4.0])


def test_real_imag_used_and_checked_against_polar_columns(tmp_path):
    K = 1e6 + 1e5j
    mag, deg = abs(K) / 1e3, math.degrees(np.angle(K))
    head = "amplitude_pp_mm,frequency_hz,stiffness_magnitude_n_per_mm,loss_angle_deg,k_real_n_per_m,k_imag_n_per_m\n"
    path = write(tmp_path, head + f"0.1,1,{mag:.6f},{deg:.6f},1e6,1e5\n")
    assert load_measured(path).K[0] == K                       # K', K'' exactly, not the rounded polar pair
    path = write(tmp_path, head + f"0.1,1,{mag:.6f},{deg:.6f},1e6,1e5\n0.1,2,999,9,1e6,1e5\n")
    err = raises_at(path, 3, "disagree", "'k_real_n_per_m'", "'loss_angle_deg'")
    assert "--columns" in err.hint
    # mapping one pair: the other is ignored
    assert load_measured(path, columns="storage=k_real_n_per_m,loss=k_imag_n_per_m").K[1] == K
    assert load_measured(path, columns="magnitude=stiffness_magnitude_n_per_mm,angle=loss_angle_deg").K[1] == \
        pytest.approx(999e3 * np.exp(1j * math.radians(9)))


def test_several_models_need_a_choice(tmp_path):
    path = write(tmp_path, "model,amplitude_pp_m,frequency_hz,k_real_n_per_m,k_imag_n_per_m\n"
                           "I,1e-4,1,1e6,1e4\nII,1e-4,1,2e6,2e4\n")
    err = raises_at(path, None, "several models", "I, II")
    assert "model=" in err.hint
    assert load_measured(path, model="II").K[0] == pytest.approx(2e6 + 2e4j)
    raises_at(path, None, "no rows of model 'III'", model="III")


def test_model_filter_without_model_column(tmp_path):
    path = write(tmp_path, f"{ENG_HEADER}\n0.1,1,1000,3\n")
    raises_at(path, None, "no 'model' column", model="I")


def test_extra_columns_blank_lines_and_header_whitespace(tmp_path):
    path = write(tmp_path, " Amplitude_pp_mm , frequency_hz,stiffness_magnitude_n_per_mm,"
                           "loss_angle_deg,note\n\n0.1, 1 ,1000,3,hello\n\n")
    data = load_measured(path)
    assert len(data) == 1 and data.frequency_hz[0] == 1.0


def test_k0_comment_and_other_comments(tmp_path):
    path = write(tmp_path, f"# rig: test bench 2\n# K0: 1200 N/mm\n#\n{ENG_HEADER}\n"
                           "0.1,1,1000,3\n")
    assert load_measured(path).K0 == pytest.approx(1.2e6)


def test_k0_argument_wins(tmp_path):
    path = write(tmp_path, f"# K0: 1.2e6 N/m\n{ENG_HEADER}\n0.1,1,1000,3\n")
    assert load_measured(path, K0=2.0e6).K0 == 2.0e6
    assert load_measured(path, K0="1.5 kN/mm").K0 == pytest.approx(1.5e6)


def test_k0_comment_errors(tmp_path):
    path = write(tmp_path, f"# K0: 1.2e6 N\n{ENG_HEADER}\n0.1,1,1000,3\n")
    raises_at(path, 1, "'1.2e6 N'", "kg*s^-2")
    path = write(tmp_path, f"# K0: -5 N/m\n{ENG_HEADER}\n0.1,1,1000,3\n")
    raises_at(path, 1, "K0 must be positive", "'-5 N/m'")
    with pytest.raises(InputError, match="K0 must be positive"):
        load_measured(path, K0=0.0)


def test_sidecar(tmp_path):
    path = write(tmp_path, f"{ENG_HEADER}\n0.1,1,1000,3\n")
    (tmp_path / "data.meta.yaml").write_text("K0: 1100 N/mm\nprovenance: rig 7\n")
    data = load_measured(path)
    assert data.K0 == pytest.approx(1.1e6) and data.provenance == "rig 7"
    assert load_measured(path, K0=1.0e6).K0 == 1.0e6


def test_sidecar_and_comment_must_agree(tmp_path):
    path = write(tmp_path, f"# K0: 1200 N/mm\n{ENG_HEADER}\n0.1,1,1000,3\n")
    (tmp_path / "data.meta.yaml").write_text("K0: 1.2e6 N/m\n")
    assert load_measured(path).K0 == pytest.approx(1.2e6)
    (tmp_path / "data.meta.yaml").write_text("K0: 1.0e6 N/m\n")
    raises_at(path, 1, "differs", "data.meta.yaml")


def test_sidecar_errors(tmp_path):
    path = write(tmp_path, f"{ENG_HEADER}\n0.1,1,1000,3\n")
    meta = tmp_path / "data.meta.yaml"
    meta.write_text("provenance: x\nk0: 1.2e6 N/m\n")
    with pytest.raises(InputError) as info:
        load_measured(path)
    assert info.value.file == str(meta) and info.value.line == 2
    assert "'k0'" in info.value.message and "did you mean 'K0'" in info.value.message
    meta.write_text("K0: 1.2 kN\n")
    with pytest.raises(InputError) as info:
        load_measured(path)
    assert (info.value.file, info.value.line, info.value.column) == (str(meta), 1, 5)
    assert "'1.2 kN'" in info.value.message
    meta.write_text("K0: [1, 2]\n")
    with pytest.raises(InputError, match="quantity"):
        load_measured(path)
    meta.write_text("provenance: [a]\n")
    with pytest.raises(InputError, match="provenance must be text"):
        load_measured(path)


# --- MeasuredData --------------------------------------------------------------------

def make_data():
    return MeasuredData(amplitude_pp_m=[2e-4, 1e-4, 2e-4, 1e-4, 1e-4],
                        frequency_hz=[5.0, 3.0, 1.0, 1.0, 2.0],
                        K=[5, 3, 1, 1j, 2j], K0=1e6, source="x.csv")


def test_amplitudes_and_at_amplitude():
    data = make_data()
    assert len(data) == 5
    assert data.amplitudes() == pytest.approx([1e-4, 2e-4])
    sub = data.at_amplitude(1e-4 * (1 + 1e-11))
    assert sub.frequency_hz.tolist() == [1.0, 2.0, 3.0]
    assert sub.K.tolist() == [1j, 2j, 3]
    assert sub.K0 == 1e6 and sub.source == "x.csv"
    assert data.at_amplitude(2e-4).frequency_hz.tolist() == [1.0, 5.0]


def test_amplitudes_merge_within_tolerance():
    data = MeasuredData([1e-4, 1e-4 * (1 + 1e-12), 3e-4], [1, 2, 3], [1, 1, 1])
    assert len(data.amplitudes()) == 2


def test_at_unknown_amplitude():
    with pytest.raises(InputError) as info:
        make_data().at_amplitude(0.3e-3)
    assert "0.3 mm" in info.value.message and "0.1, 0.2" in info.value.hint
    assert info.value.file == "x.csv"


def test_properties_and_immutability():
    data = MeasuredData([1e-4], [1.0], [1e6 * np.exp(1j * np.radians(30.0))])
    assert data.magnitude_n_per_mm == pytest.approx([1000.0])
    assert data.loss_angle_deg == pytest.approx([30.0])
    with pytest.raises(ValueError):
        data.K[0] = 0
    with pytest.raises(AttributeError):
        data.K0 = 3.0
    with pytest.raises(ValueError):
        MeasuredData([1e-4, 2e-4], [1.0], [1.0])


# --- errors --------------------------------------------------------------------------

def test_missing_file(tmp_path):
    raises_at(tmp_path / "nope.csv", None, "not found")


@pytest.mark.parametrize("text, message", [("", "empty"), ("\n  \n", "empty"),
                                           ("# K0: 1 N/m\n", "no header")])
def test_empty_file(tmp_path, text, message):
    raises_at(write(tmp_path, text), None, message)


@pytest.mark.parametrize("header, missing", [
    ("amplitude_pp_mm,stiffness_magnitude_n_per_mm,loss_angle_deg", "frequency_hz"),
    ("frequency_hz,stiffness_magnitude_n_per_mm,loss_angle_deg", "amplitude_pp_mm"),
    ("amplitude_pp_mm,frequency_hz,stiffness_magnitude_n_per_mm", "loss_angle_deg"),
    ("amplitude_pp_mm,frequency_hz,loss_angle_deg", "stiffness_magnitude_n_per_mm"),
    ("amplitude_pp_m,frequency_hz,k_real_n_per_m", "k_imag_n_per_m"),
    ("amplitude_pp_m,frequency_hz,k_imag_n_per_m", "k_real_n_per_m"),
    ("amplitude_pp_m,frequency_hz", "the stiffness"),
])
def test_missing_columns(tmp_path, header, missing):
    path = write(tmp_path, f"# K0: 1 N/m\n{header}\n1,2,3\n")
    err = raises_at(path, 2, "missing column", missing, header.split(",")[0])
    assert "are recognised" in err.hint and "k_real_n_per_m" in err.hint and "--columns" in err.hint
    assert ENG_HEADER.replace(",", ", ") in err.hint


def test_semicolon_separated_hint(tmp_path):
    path = write(tmp_path, ENG_HEADER.replace(",", ";") + "\n0.1;1;1000;3\n")
    err = raises_at(path, 1, "missing column")
    assert "';'" in err.hint


def test_duplicate_header_column(tmp_path):
    raises_at(write(tmp_path, f"{ENG_HEADER},frequency_hz\n0.1,1,1000,3,1\n"), 1,
              "'frequency_hz' appears twice")


@pytest.mark.parametrize("row, fragments", [
    ("0.1,abc,1000,3", ("non-numeric", "'abc'", "frequency_hz")),
    ("0.1,,1000,3", ("empty value", "frequency_hz")),
    ("0.1,1,1000,nan", ("non-finite", "'nan'", "loss_angle_deg")),
    ("0.1,1,inf,3", ("non-finite", "'inf'", "stiffness_magnitude_n_per_mm")),
    ("0.1,0,1000,3", ("'frequency_hz' must be positive", "'0'")),
    ("0.1,-2,1000,3", ("'frequency_hz' must be positive", "'-2'")),
    ("-0.1,1,1000,3", ("'amplitude_pp_mm' must be positive", "'-0.1'")),
    ("0.1,1,0,3", ("'stiffness_magnitude_n_per_mm' must be positive", "'0'")),
    ("0.1,1,1000", ("3 values", "4 columns")),
    ("0.1,1,1000,3,7", ("5 values", "4 columns")),
])
def test_bad_values_name_line_and_value(tmp_path, row, fragments):
    path = write(tmp_path, f"# comment\n{ENG_HEADER}\n0.5,1,1000,3\n{row}\n")
    err = raises_at(path, 4, *fragments)
    assert str(err).startswith(f"{path}:4:")


def test_zero_complex_stiffness(tmp_path):
    path = write(tmp_path, "amplitude_pp_m,frequency_hz,k_real_n_per_m,k_imag_n_per_m\n"
                           "1e-4,1,0,0\n")
    raises_at(path, 2, "zero")


def test_bad_converged_value(tmp_path):
    path = write(tmp_path, "amplitude_pp_m,frequency_hz,k_real_n_per_m,k_imag_n_per_m,converged\n"
                           "1e-4,1,1,1,maybe\n")
    raises_at(path, 2, "converged", "'maybe'")


def test_duplicate_point_names_both_lines(tmp_path):
    path = write(tmp_path, f"{ENG_HEADER}\n0.1,1,1000,3\n0.5,1,1000,3\n0.10,1.0,900,2\n")
    raises_at(path, 4, "duplicate", "0.1 mm", "1 Hz", "lines 2 and 4")


def test_no_data_rows(tmp_path):
    raises_at(write(tmp_path, f"{ENG_HEADER}\n"), None, "no data rows")
    path = write(tmp_path, "amplitude_pp_m,frequency_hz,k_real_n_per_m,k_imag_n_per_m,converged\n"
                           "1e-4,1,,,false\n1e-4,2,,,\n")
    raises_at(path, None, "no data rows", "2 rows skipped")


# --- writing -------------------------------------------------------------------------

def test_write_round_trip(tmp_path):
    original = load_measured(EXAMPLE)
    out = tmp_path / "out.csv"
    write_measured_csv(out, original)
    lines = out.read_text(encoding="utf-8").splitlines()
    assert lines[0] == "# K0: 1200000 N/m"
    assert lines[1] == ENG_HEADER
    assert lines[2] == "0.1,1,1332.48,3.472"
    back = load_measured(out)
    assert len(back) == 200 and back.K0 == original.K0
    np.testing.assert_allclose(back.amplitude_pp_m, original.amplitude_pp_m, rtol=1e-12)
    np.testing.assert_allclose(back.frequency_hz, original.frequency_hz, rtol=1e-12)
    np.testing.assert_allclose(back.K, original.K, rtol=1e-10)


def test_write_without_k0_comment_is_plain_shared_format(tmp_path):
    data = MeasuredData([1e-4], [2.0], [1e6 + 1e5j], K0=1e6)
    out = tmp_path / "plain.csv"
    write_measured_csv(out, data, k0_comment=False)
    assert out.read_text().splitlines()[0] == ENG_HEADER
    assert load_measured(out).K0 is None


def test_write_is_atomic_and_overwrites(tmp_path):
    out = tmp_path / "out.csv"
    out.write_text("old content\n")
    data = MeasuredData([1e-3, 2e-3], [1.0, 1.0], [1e6, 2e6 + 1e5j])
    write_measured_csv(out, data)
    assert "old content" not in out.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]   # no temp file left
    assert load_measured(out).K == pytest.approx([1e6, 2e6 + 1e5j])


def test_write_failure_leaves_target_untouched(tmp_path, monkeypatch):
    out = tmp_path / "out.csv"
    out.write_text("old\n")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr("bushframe.data.os.replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write_measured_csv(out, MeasuredData([1e-3], [1.0], [1e6]))
    assert out.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_write_into_missing_directory(tmp_path):
    with pytest.raises(InputError, match="cannot write"):
        write_measured_csv(tmp_path / "no" / "out.csv", MeasuredData([1e-3], [1.0], [1e6]))
