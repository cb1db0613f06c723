"""The output folder of a study: the manifest, one part file per finished task, the merged tables.

``DIR/study.json`` says which study the folder holds (the hash of everything
that determines its numbers). Each finished task is written at once as
``DIR/parts/task-NNNNNN.points.parquet`` and ``...variants.parquet``
(points first; a task counts as finished when its variants part exists), so
an interrupted study loses at most the tasks in flight, and ``--resume``
finds what is done without recomputing it. At the end the parts are merged
into ``DIR/points.parquet`` and ``DIR/variants.parquet``. Every file is
written atomically; missing values are nulls, never NaN.
"""
from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..output import atomic_write
from ..parameters import amplitude_key

__all__ = ["StudyStore", "points_table", "variants_table", "merit_columns", "write_parquet", "nullable"]

_PART = re.compile(r"task-(\d{6})\.variants\.parquet$")


def nullable(values, dtype=None):
    """A pyarrow array with nulls where ``values`` are not finite (floats) or None."""
    import pyarrow as pa  # noqa: PLC0415

    v = np.asarray(values)
    if v.dtype.kind in "fc":
        return pa.array(v.astype(float), mask=~np.isfinite(v), type=dtype or pa.float64())
    if v.dtype.kind == "O":
        return pa.array([None if x is None else str(x) for x in v], type=pa.string())
    return pa.array(v, type=dtype)


def merit_columns(merits: dict, amplitudes_m, named_hz) -> list[tuple[str, str, np.ndarray]]:
    """Flat ``(column, merit, values (V,))`` of the figures of merit: ``name@0.1mm`` and ``name@0.1mm@10Hz``."""
    out = []
    for name, arr in merits.items():
        for a, amp in enumerate(amplitudes_m):
            if arr.ndim == 2:
                out.append((f"{name}@{amplitude_key(amp)}", name, arr[:, a]))
            else:
                for j, f in enumerate(named_hz):
                    out.append((f"{name}@{amplitude_key(amp)}@{f:g}Hz", name, arr[:, a, j]))
    return out


def points_table(res: dict, amplitudes_m, freqs):
    """The points of a task result as a pyarrow table (variant x amplitude x frequency)."""
    import pyarrow as pa  # noqa: PLC0415

    n, A, F = res["K"].shape
    K = res["K"].reshape(-1)
    conv = res["converged"].reshape(-1)
    with np.errstate(all="ignore"):
        cols = {
            "variant": pa.array(np.repeat(res["variant"], A * F), type=pa.int64()),
            "amplitude_pp_mm": pa.array(np.tile(np.repeat(np.asarray(amplitudes_m) * 1e3, F), n)),
            "frequency_hz": pa.array(np.tile(np.asarray(freqs, dtype=float), n * A)),
            "k_real_n_per_m": nullable(K.real),
            "k_imag_n_per_m": nullable(K.imag),
            "stiffness_magnitude_n_per_mm": nullable(np.abs(K) / 1e3),
            "loss_angle_deg": nullable(np.degrees(np.angle(K))),
            "converged": pa.array(conv, type=pa.bool_()),
            "reason_code": pa.array(res["reason_code"].reshape(-1).astype(np.int16), type=pa.int16()),
            "reason": nullable(res["reason"].reshape(-1)),
            "min_pressure_pa": nullable(np.where(conv, res["p_min_pa"].reshape(-1), np.nan)),
        }
    return pa.table(cols)


def variants_table(res: dict, keys: list, values: np.ndarray, amplitudes_m, named_hz, tasks: np.ndarray):
    """One row per variant of a task result: parameters, status, figures of merit."""
    import pyarrow as pa  # noqa: PLC0415

    conv = res["converged"].reshape(len(res["variant"]), -1)
    cols = {"variant": pa.array(res["variant"], type=pa.int64()), "task": pa.array(tasks, type=pa.int64())}
    for j, k in enumerate(keys):
        cols[k] = pa.array(values[:, j].astype(float))
    cols["status"] = nullable(res["status"])
    cols["reason"] = nullable(res["status_reason"])
    cols["n_points"] = pa.array(np.full(len(res["variant"]), conv.shape[1]), type=pa.int64())
    cols["n_converged"] = pa.array(conv.sum(axis=1), type=pa.int64())
    for col, _, v in merit_columns(res["merits"], amplitudes_m, named_hz):
        cols[col] = nullable(v)
    return pa.table(cols)


def write_parquet(path: Path, table, metadata: dict | None = None) -> None:
    """Write a table as Parquet, atomically (to a temporary file, then renamed)."""
    import pyarrow as pa  # noqa: PLC0415
    import pyarrow.parquet as pq  # noqa: PLC0415

    if metadata:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                               b"bushframe": json.dumps(metadata, sort_keys=True).encode()})
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd")
    atomic_write(path, sink.getvalue())
    del pa


class StudyStore:
    """The output folder of one study (see the module docstring)."""

    def __init__(self, out_dir: str | Path, digest: str, n_tasks: int):
        self.dir = Path(out_dir)
        self.parts = self.dir / "parts"
        self.digest, self.n_tasks = digest, int(n_tasks)

    def manifest_path(self) -> Path:
        return self.dir / "study.json"

    def begin(self, resume: bool, record: dict) -> list[int]:
        """Prepare the folder; the finished tasks (``resume``) or none (a fresh study: old parts removed).

        Raises
        ------
        InputError
            ``resume`` on a folder that holds another study, or none.
        """
        try:
            self.parts.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create the output folder: {exc.strerror or exc}", file=str(self.dir),
                             hint="choose another folder with --out") from None
        done: list[int] = []
        if resume:
            try:
                old = json.loads(self.manifest_path().read_text(encoding="utf-8"))
            except (OSError, ValueError):
                raise InputError("--resume: the folder holds no study to resume (no readable study.json)",
                                 file=str(self.dir), hint="run without --resume to start the study") from None
            if old.get("digest") != self.digest:
                raise InputError("--resume: the folder holds another study (its study file, model or settings "
                                 "differ)", file=str(self.dir),
                                 hint="resume with the same study file, or start anew in another folder")
            done = self.finished()
        else:
            for p in self.parts.glob("task-*.parquet"):
                p.unlink()
        atomic_write(self.manifest_path(), json.dumps({**record, "digest": self.digest, "n_tasks": self.n_tasks,
                                                       "complete": False}, indent=2, sort_keys=True))
        return done

    def finished(self) -> list[int]:
        """Tasks whose two part files are on disk."""
        out = []
        for p in self.parts.glob("task-*.variants.parquet"):
            m = _PART.search(p.name)
            if m and (self.parts / f"task-{m.group(1)}.points.parquet").exists() and int(m.group(1)) < self.n_tasks:
                out.append(int(m.group(1)))
        return sorted(out)

    def write_task(self, task: int, points, variants) -> None:
        """The two part files of a finished task (points first: the variants part marks it finished)."""
        write_parquet(self.parts / f"task-{task:06d}.points.parquet", points)
        write_parquet(self.parts / f"task-{task:06d}.variants.parquet", variants)

    def read_parts(self, kind: str):
        """All part tables of ``kind`` (``points`` or ``variants``), in task order, as one table."""
        import pyarrow as pa  # noqa: PLC0415
        import pyarrow.parquet as pq  # noqa: PLC0415

        tables = [pq.read_table(self.parts / f"task-{k:06d}.{kind}.parquet") for k in self.finished()]
        return pa.concat_tables(tables) if tables else None

    def finish(self, points, variants, metadata: dict, record: dict) -> dict[str, Path]:
        """Write the merged tables and the completed manifest; remove the parts."""
        paths = {"points.parquet": self.dir / "points.parquet", "variants.parquet": self.dir / "variants.parquet"}
        write_parquet(paths["points.parquet"], points, metadata)
        write_parquet(paths["variants.parquet"], variants, metadata)
        atomic_write(self.manifest_path(), json.dumps({**record, "digest": self.digest, "n_tasks": self.n_tasks,
                                                       "complete": True}, indent=2, sort_keys=True, default=str))
        return paths
