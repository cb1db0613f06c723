"""Measured dynamic stiffness data: loading, checking and writing.

A data set is a table of points (peak-to-peak amplitude, frequency, complex
dynamic stiffness ``K = |K| exp(i phi)``), held in SI in :class:`MeasuredData`.

:func:`load_measured` reads a CSV file or an Excel workbook (``.xlsx``, the
first sheet or a named one). Lines above the table (a rig's test header) are
skipped: the header row is the first row that names two quantities. Each
column is recognised by its header:

- bushframe's own names (``amplitude_pp_mm``, ``frequency_hz``,
  ``stiffness_magnitude_n_per_mm``, ``loss_angle_deg``, ``k_real_n_per_m``,
  ``k_imag_n_per_m``, ...), or
- a documented synonym with its unit in brackets or parentheses
  (``Frequency [Hz]``, ``Amplitude p-p [mm]``, ``|K*| [N/mm]``,
  ``Phase [deg]``, ``K' [N/m]``, ``K'' [N/m]``): :data:`SYNONYMS`, units read
  by :func:`bushframe.units.parse_unit`. An amplitude must say p-p or peak;
  bushframe works with peak-to-peak amplitudes, a peak amplitude is doubled.
- anything else through a mapping (``--columns frequency=Freq [Hz],...`` or
  the sidecar's ``columns:`` key).

A quantity that two columns could hold, a header without a unit, a unit of
the wrong dimension: each is an :class:`~bushframe.errors.InputError` naming
the file, the row and the column, and the fix. If a ``converged`` column is
present (bushframe's own stiffness.csv), rows whose value is false or empty
are skipped and counted. Comment lines ``# key: value`` may appear above the
table; ``# K0: 1.2e6 N/m`` gives the static stiffness. So may a sidecar
``<stem>.meta.yaml`` next to the file (keys :data:`SIDECAR_KEYS`). Precedence
for K0: the ``K0`` argument, else the comment and the sidecar, which must
agree if both are given.
"""
from __future__ import annotations

import os  # noqa: F401 - tests patch bushframe.data.os.replace (the atomic write of write_measured_csv)

from .columns import COLUMN_KEYS, PEAK_TO_PEAK_WORDS, PEAK_WORDS, SYNONYMS, parse_column_mapping
from .measured import ENGINEERING_COLUMNS, MeasuredData, write_measured_csv
from .reader import SIDECAR_KEYS, WORKBOOK_SUFFIXES, load_measured

__all__ = ["MeasuredData", "load_measured", "write_measured_csv", "ENGINEERING_COLUMNS", "SYNONYMS",
           "COLUMN_KEYS", "PEAK_TO_PEAK_WORDS", "PEAK_WORDS", "SIDECAR_KEYS", "WORKBOOK_SUFFIXES",
           "parse_column_mapping"]
