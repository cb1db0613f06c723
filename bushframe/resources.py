"""Files that ship with bushframe: model files found by name, the example data set.

Model files are found through the entry-point group ``bushframe.models``. Each
entry names a package (``collection = "package"``) whose ``*.yaml`` files are
models, called by their file stem. bushframe's own six register exactly as a
third-party distribution does (the repository's top-level ``model_defs/`` is
installed as the data package ``bushframe.model_defs``)::

    [project.entry-points."bushframe.models"]
    bushframe = "bushframe.model_defs"      # bushframe's pyproject.toml
    mybushings = "mybushings.models"        # a third-party package

A *bare* name (``IV-1`` or ``IV-1.yaml``: no folder) that is not a file in the
current folder resolves to the shipped model of that name
(:func:`resolve_model`); a file of that name, or of that name with ``.yaml``
added, in the current folder wins, and the note says which file was used.
The example data set (the repository's ``examples/data/``, installed as
``bushframe.example_data``) is found the same way by :func:`resolve_data`.
Every file is read through :mod:`importlib.resources`, so the lookups work
from an installed wheel, an editable install and the source tree alike.
"""
from __future__ import annotations

import atexit
import importlib.metadata as md
import importlib.resources
import importlib.util
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError

__all__ = ["MODEL_GROUP", "BUILTIN_MODELS_PACKAGE", "EXAMPLE_DATA_PACKAGE", "ShippedFile", "ModelCollection",
           "Resolved", "model_collections", "shipped_models", "find_shipped_model", "resolve_model",
           "builtin_models_dir", "example_data_dir", "example_data_sets", "resolve_data", "first_sentence",
           "refresh"]

#: The entry-point group every model collection registers in.
MODEL_GROUP = "bushframe.models"
#: The data package of bushframe's own model files (the repository's ``model_defs/``).
BUILTIN_MODELS_PACKAGE = "bushframe.model_defs"
#: The data package of the example data set (the repository's ``examples/data/``).
EXAMPLE_DATA_PACKAGE = "bushframe.example_data"

_MODEL_SUFFIXES = (".yaml", ".yml")
#: Where the two data packages live in a source tree (the fallback when they cannot be imported: running
#: from a clone that is not installed, or an editable install made before they existed).
_SOURCE_FOLDERS = {BUILTIN_MODELS_PACKAGE: ("model_defs",), EXAMPLE_DATA_PACKAGE: ("examples", "data")}
_collections: list | None = None
_extracted: list[str] = []  # temporary folders of resources that were not plain files (zip imports)


@dataclass(frozen=True)
class ShippedFile:
    """One file shipped by an installed package: a model file, or the example data set.

    Attributes
    ----------
    name : str
        The name it is found by: the file stem for a model (``IV-1``), the
        file name for a data set.
    path : Path
        The file.
    collection : str
        The entry-point name of its collection (``bushframe``).
    distribution : str
        The distribution that ships it (``bushframe``).
    kind : str
        ``model`` or ``example data set``, for messages.
    """

    name: str
    path: Path
    collection: str
    distribution: str
    kind: str = "model"

    @property
    def origin(self) -> str:
        """``the shipped model IV-1 of bushframe``, for messages."""
        who = self.distribution if self.distribution == self.collection else f"{self.distribution} ({self.collection})"
        return f"the shipped {self.kind} {self.name} of {who}"

    def description(self) -> str:
        """The first sentence of the file's ``description:`` ("" when it has none or cannot be read)."""
        import yaml  # noqa: PLC0415

        try:
            data = yaml.safe_load(self.path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError):
            return ""
        text = data.get("description") if isinstance(data, dict) else None
        return first_sentence(text) if isinstance(text, str) else ""


@dataclass(frozen=True)
class ModelCollection:
    """One entry of the ``bushframe.models`` group: a package of model files.

    Attributes
    ----------
    name : str
        Entry-point name.
    package : str
        The package holding the ``*.yaml`` files.
    distribution : str
        The distribution that registers it.
    models : tuple of ShippedFile
        Its models, sorted by name.
    error : str or None
        Why the package could not be read (then ``models`` is empty).
    """

    name: str
    package: str
    distribution: str
    models: tuple = ()
    error: str | None = None


@dataclass(frozen=True)
class Resolved:
    """Where a model or data argument was found.

    Attributes
    ----------
    path : Path
        The file to read.
    requested : str
        What was asked for (``IV-1``).
    shipped : ShippedFile or None
        The shipped file used, when the name was not a file here.
    shadowed : ShippedFile or None
        A shipped file of that name that a file in the current folder won over.
    note : str
        One sentence saying which file was used when a shipped file was
        involved (used, or won over); "" for an ordinary path.
    """

    path: Path
    requested: str
    shipped: ShippedFile | None = None
    shadowed: ShippedFile | None = None
    note: str = field(default="", compare=False)


def first_sentence(text: str) -> str:
    """The first sentence of ``text`` on one line (up to a full stop followed by a capital letter)."""
    one_line = " ".join(str(text).split())
    head = re.split(r"(?<=\.)\s+(?=[A-Z])", one_line, maxsplit=1)[0]
    return head


def refresh() -> None:
    """Forget the scanned collections (after installing a package at run time, in tests)."""
    global _collections
    _collections = None


def _cleanup_extracted() -> None:
    for folder in _extracted:
        shutil.rmtree(folder, ignore_errors=True)


atexit.register(_cleanup_extracted)


def _package_folder(package: str) -> Path:
    """The folder of ``package``'s files as a real path (copied out when it is not one, e.g. a zip import).

    Raises
    ------
    ImportError
        The package cannot be imported.
    """
    try:
        root = importlib.resources.files(package)
    except ModuleNotFoundError:
        source = Path(__file__).resolve().parents[1].joinpath(*_SOURCE_FOLDERS.get(package, ("\0",)))
        if package in _SOURCE_FOLDERS and source.is_dir():
            return source
        raise
    if isinstance(root, Path):
        return root
    spec = importlib.util.find_spec(package)
    for loc in (spec.submodule_search_locations or []) if spec else []:
        if Path(loc).is_dir():
            return Path(loc)
    folder = Path(tempfile.mkdtemp(prefix="bushframe-resources-"))
    _extracted.append(str(folder))
    for item in root.iterdir():
        if item.is_file():
            (folder / item.name).write_bytes(item.read_bytes())
    return folder


def _read_collection(ep: md.EntryPoint) -> ModelCollection:
    dist = getattr(ep, "dist", None)
    package = ep.value.split(":")[0].strip()
    dist_name = dist.metadata["Name"] if dist is not None else ("bushframe" if package == BUILTIN_MODELS_PACKAGE
                                                                else "?")
    try:
        folder = _package_folder(package)
        files = sorted(p for p in folder.iterdir() if p.suffix in _MODEL_SUFFIXES and p.is_file())
    except Exception as exc:  # any failure of a third-party package is contained, as for plugins
        return ModelCollection(ep.name, package, dist_name,
                               error=f"model collection {ep.name!r} ({package}, from {dist_name}) cannot be read: "
                                     f"{type(exc).__name__}: {exc}")
    models = tuple(ShippedFile(p.stem, p, ep.name, dist_name) for p in files)
    return ModelCollection(ep.name, package, dist_name, models)


def model_collections() -> list[ModelCollection]:
    """Every installed model collection (entry-point group ``bushframe.models``), sorted by name."""
    global _collections
    if _collections is None:
        seen = {}
        for ep in md.entry_points(group=MODEL_GROUP):
            key = (ep.name, ep.value)
            if key not in seen:  # the same distribution seen twice on sys.path
                seen[key] = _read_collection(ep)
        if not any(c.package == BUILTIN_MODELS_PACKAGE for c in seen.values()):  # metadata older than the group
            seen[("bushframe", BUILTIN_MODELS_PACKAGE)] = _read_collection(
                md.EntryPoint("bushframe", BUILTIN_MODELS_PACKAGE, MODEL_GROUP))
        _collections = sorted(seen.values(), key=lambda c: (c.name != "bushframe", c.name))
    return _collections


def shipped_models() -> dict[str, list[ShippedFile]]:
    """Model name -> the shipped files of that name (more than one when two packages ship it)."""
    out: dict[str, list[ShippedFile]] = {}
    for coll in model_collections():
        for m in coll.models:
            out.setdefault(m.name, []).append(m)
    return out


def _bare(text: str) -> bool:
    """Whether ``text`` is a plain name: no folder part, not absolute, not ``.``/``..``."""
    return bool(text) and text not in (".", "..") and "/" not in text and os.sep not in text \
        and not (os.altsep and os.altsep in text)


def _model_stem(text: str) -> str:
    p = Path(text)
    return p.stem if p.suffix in _MODEL_SUFFIXES else text


def find_shipped_model(name: str) -> ShippedFile | None:
    """The shipped model called ``name`` (``IV-1`` or ``IV-1.yaml``), None when no package ships it.

    Raises
    ------
    InputError
        Two installed packages ship a model of that name.
    """
    found = shipped_models().get(_model_stem(name), [])
    if len(found) > 1:
        where = " and ".join(f"{m.distribution} ({m.path})" for m in found)
        raise InputError(f"model {_model_stem(name)!r} is shipped by more than one package: {where}",
                         file=name, hint="give the path of the file you mean, or uninstall one of the packages")
    return found[0] if found else None


def _unknown_model_error(text: str) -> InputError:
    from .yamlio import did_you_mean  # noqa: PLC0415

    names = sorted(shipped_models())
    sugg = did_you_mean(_model_stem(text), names)
    broken = [c.error for c in model_collections() if c.error]
    hint = (f"give the path of a model file, or one of the shipped models: {', '.join(names) or '(none)'}"
            f" (bushframe models lists them)" + (f"; did you mean {sugg!r}?" if sugg else "")
            + "".join(f"; {b}" for b in broken))
    return InputError("no model file of that name in the current folder, and no installed package ships a model "
                      "of that name", file=text, hint=hint)


def resolve_model(path: str | os.PathLike) -> Resolved:
    """The model file that ``path`` means: a file, else the shipped model of that bare name.

    Parameters
    ----------
    path : str or path-like
        A model file, or a bare model name (``IV-1``, ``IV-1.yaml``).

    Returns
    -------
    Resolved
        ``note`` says which file was used when a shipped model was involved
        (the shipped one, or a file here that has the name of a shipped one);
        it is empty for an ordinary path.

    Raises
    ------
    InputError
        A bare name that is neither a file here nor a shipped model (the hint
        lists the shipped models), or one shipped by two packages.
    """
    text = os.fspath(path)
    local = Path(text)
    if not _bare(text):
        return Resolved(local, text)
    candidates = [local] + ([Path(text + ".yaml")] if local.suffix not in _MODEL_SUFFIXES else [])
    here = next((c for c in candidates if c.is_file()), None)
    shipped = find_shipped_model(text)
    if here is not None:
        same = shipped is not None and here.resolve() == shipped.path.resolve()  # run inside the shipped folder
        note = (f"{text}: using the file in the current folder ({here.resolve()}), not {shipped.origin} "
                f"({shipped.path})" if shipped and not same else "")
        return Resolved(here, text, None, shipped, note)
    if shipped is None:
        raise _unknown_model_error(text)
    return Resolved(shipped.path, text, shipped, None,
                    f"{text}: no such file in the current folder; using {shipped.origin} ({shipped.path})")


def builtin_models_dir() -> Path:
    """The folder of bushframe's own model files I.yaml ... IV-2.yaml (the installed ``model_defs``)."""
    return _package_folder(BUILTIN_MODELS_PACKAGE)


def example_data_dir() -> Path:
    """The folder of the example data set (the installed ``examples/data``)."""
    return _package_folder(EXAMPLE_DATA_PACKAGE)


def example_data_sets() -> list[Path]:
    """The shipped example data files (``measured_dynamic_stiffness.csv``), sorted."""
    return sorted(p for p in example_data_dir().iterdir() if p.suffix == ".csv" and p.is_file())


def resolve_data(path: str | os.PathLike) -> Resolved:
    """The data file that ``path`` means: a file, else the shipped example data set of that bare name.

    A bare ``measured_dynamic_stiffness.csv`` (or ``measured_dynamic_stiffness``)
    that is not a file here is the shipped example data set. Anything else is
    returned as given, for the data reader to report.

    Parameters
    ----------
    path : str or path-like
        A data file or a bare data-set name.

    Returns
    -------
    Resolved
        With ``note`` as for :func:`resolve_model`.
    """
    text = os.fspath(path)
    local = Path(text)
    if not _bare(text):
        return Resolved(local, text)
    stem = local.stem if local.suffix == ".csv" else text
    shipped_path = next((p for p in example_data_sets() if p.stem == stem), None)
    shipped = (ShippedFile(shipped_path.name, shipped_path, "bushframe", "bushframe", "example data set")
               if shipped_path else None)
    if local.is_file():
        same = shipped is not None and local.resolve() == shipped.path.resolve()
        note = (f"{text}: using the file in the current folder ({local.resolve()}), not {shipped.origin} "
                f"({shipped.path})" if shipped and not same else "")
        return Resolved(local, text, None, shipped, note)
    if shipped is None:
        return Resolved(local, text)
    return Resolved(shipped.path, text, shipped, None,
                    f"{text}: no such file in the current folder; using {shipped.origin} ({shipped.path})")
