"""The design-study tutorial (docs/tutorials/design-study.md) runs as written, and its claims hold."""
from __future__ import annotations

import csv
import os
import shutil
import subprocess

import pyarrow.parquet as pq
import pytest

from conftest import ROOT, needs_clone

SCRIPT = ROOT / "examples" / "sweeps" / "run-tolerance.sh"


@pytest.mark.slow
@needs_clone
@pytest.mark.skipif(shutil.which("bash") is None or shutil.which("bushframe") is None,
                    reason="needs bash and the bushframe command on PATH")
def test_tolerance_tutorial_runs_and_its_claims_hold(tmp_path):
    res = subprocess.run(["bash", str(SCRIPT)], cwd=ROOT, env=dict(os.environ, OUT=str(tmp_path), MPLBACKEND="Agg"),
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    out = tmp_path / "tolerance-IV-1"
    var = pq.read_table(out / "variants.parquet")
    assert var.num_rows == 96 and set(var.column("status").to_pylist()) == {"ok"}
    st = {(r["merit"], r["parameter"]): float(r["value"]) for r in csv.DictReader(open(out / "sensitivity.csv"))
          if r["index"] == "ST"}
    # the page: the track inertance sets the frequency of the loss-angle peak ...
    top = max(("k_r", "I_i", "eta_c", "A_x"), key=lambda k: st[("loss_peak_hz@0.1mm", k)])
    assert top == "I_i"
    # ... and the rubber stiffness the high-frequency stiffness
    top = max(("k_r", "I_i", "eta_c", "A_x"), key=lambda k: st[("k_n_per_mm@2mm@40Hz", k)])
    assert top == "k_r"
    assert "loss_peak_hz@0.1mm: I_i" in res.stdout
