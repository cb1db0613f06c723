"""Model variants: a model file that ``extends:`` a base model and patches it.

A variant names its base and says only what differs::

    bushframe: 1
    name: IV-2-linear-track
    extends: IV-2                      # a file relative to this one, or a shipped model's name
    parameters:
      add:
        R_l: {value: 1.0e8, unit: N*s/m^5, min: 0, max: 1.0e11, vary: true}
      change:
        xi_R: {value: 1.5}             # only the keys given; the base's unit, bounds, vary are kept
    network:
      replace:                         # the whole element, at the base element's position
        - {name: track_resistance, type: turbulent_resistor, between: [track, mid], xi: xi_R, beta: beta_R}
      add:
        - {name: track_laminar, type: resistor, between: [mid, chamber2], R: R_l}

:func:`resolve_model_file` applies the chain of bases (a base may itself be
a variant) and returns the merged mapping, which is exactly what a model file
written out in full would contain, with a locator that places every value in
the file it came from: an error in a patched element points at the variant's
line, an error in an inherited one at the base's line.
:func:`resolved_model_text` writes the merged mapping as a complete model file.
The patch itself is applied by :mod:`bushframe.patch`; positions in the merged
mapping are kept by :class:`~bushframe.yamlio.MergedLocator`.
The keys and rules are documented in ``docs/reference/model-file.md``.
"""
from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from .errors import InputError
from .patch import apply_patch
from .schema import NetworkPatch, ParametersPatch, PatchFile
from .yamlio import Locator, MergedLocator, did_you_mean, load_yaml, reads_as_string

__all__ = ["MAX_CHAIN", "MergedLocator", "ResolvedModelFile", "resolve_model_file", "resolved_model_text"]

#: Most files in one chain of ``extends:`` (the variant and its bases).
MAX_CHAIN = 32

_MODEL_SUFFIXES = (".yaml", ".yml")


@dataclass
class ResolvedModelFile:
    """A model file with its ``extends:`` chain applied.

    Attributes
    ----------
    data : dict
        The merged model mapping: what a file written out in full contains (no ``extends``).
    locator : Locator or MergedLocator
        Where each value of ``data`` came from.
    chain : list of (str, Path)
        (display name, file) of the file itself, then its base, the base's base, ...
    sha256 : str
        Hash of the file's text; for a variant, of the hashes of every file of the chain.
    """

    data: dict
    locator: Any
    chain: list[tuple[str, Path]] = field(default_factory=list)
    sha256: str = ""

    @property
    def is_variant(self) -> bool:
        """Whether the file extends a base."""
        return len(self.chain) > 1

    def origin(self, path: Iterable) -> str:
        """``file:line`` where the value at ``path`` of :attr:`data` is written."""
        file, line, _ = self.locator.place(path)
        return f"{file}:{line}" if line is not None else file


def resolve_model_file(path: str | os.PathLike, *, text: str | None = None,
                       loaded: tuple[dict, Locator] | None = None) -> ResolvedModelFile:
    """Read a model file and apply its ``extends:`` chain.

    Parameters
    ----------
    path : str or path-like
        The model file (its folder is where relative ``extends:`` paths start).
    text : str, optional
        The file's text, if already read.
    loaded : (dict, Locator), optional
        The file as :func:`~bushframe.yamlio.load_yaml` returned it (then it is not read again).

    Returns
    -------
    ResolvedModelFile
        For a file without ``extends:``, its own mapping and locator.

    Raises
    ------
    InputError
        A bad patch, a missing or non-model base, a cycle: located at the
        variant's line (or the base's line when the base is at fault), with
        the fix.
    """
    display = os.fspath(path)
    if text is None and loaded is None:
        from .yamlio import read_text

        text = read_text(display)
    if loaded is None:
        loaded = load_yaml(display, text=text)
    return _resolve(display, Path(display), loaded, text, ())


def _sha(text: str | None, file: Path) -> str:
    raw = text.encode("utf-8") if text is not None else file.read_bytes()
    return hashlib.sha256(raw).hexdigest()


def _resolve(display: str, file: Path, loaded: tuple[dict, Locator], text: str | None,
             stack: tuple[tuple[str, Path], ...]) -> ResolvedModelFile:
    data, loc = loaded
    if not isinstance(data, dict) or "extends" not in data:
        return ResolvedModelFile(data, loc, [(display, file)], _sha(text, file))
    try:
        patch = PatchFile.model_validate(data)
    except ValidationError as exc:
        raise _patch_error(exc, data, loc) from None
    if len(stack) + 1 >= MAX_CHAIN:
        raise loc.error(("extends",), f"more than {MAX_CHAIN} files in this chain of extends:",
                        "extend the model you mean directly")
    base_display, base_file = _find_base(patch.extends, display, file, loc)
    here = stack + ((display, file),)
    real = base_file.resolve()
    for d, f in here:
        if f.resolve() == real:
            cycle = " -> ".join([d for d, _ in here[[g.resolve() for _, g in here].index(real):]] + [base_display])
            raise loc.error(("extends",), f"extends: cycle: {cycle}",
                            "a model cannot extend itself, directly or through other files: remove one of these "
                            "extends: (or point it at a full model file)")
    if Path(base_display).suffix not in _MODEL_SUFFIXES:
        raise loc.error(("extends",), f"extends: {base_display} is not a model file (a model file is YAML: .yaml)",
                        "give a bushframe model file, e.g. extends: IV-2")
    base_loaded = load_yaml(base_display)
    _check_is_model(base_loaded, base_display, loc)
    base = _resolve(base_display, base_file, base_loaded, None, here)
    merged, mounts = apply_patch(base.data, base.locator, data, loc, patch)
    digest = hashlib.sha256("".join([_sha(text, file)] + [base.sha256]).encode()).hexdigest()
    return ResolvedModelFile(merged, MergedLocator(display, mounts), [(display, file)] + base.chain, digest)


# ---------------------------------------------------------------------------
# finding and checking the base
# ---------------------------------------------------------------------------

def _find_base(target: str, display: str, file: Path, loc: Locator) -> tuple[str, Path]:
    """The base file ``extends: target`` means: a file relative to ``file``, else a shipped model."""
    from .resources import find_shipped_model, shipped_models

    folder = Path(display).parent
    given = Path(target).expanduser()
    candidates = [given] if given.is_absolute() else [folder / given]
    if given.suffix not in _MODEL_SUFFIXES:
        candidates.append(candidates[0].with_name(candidates[0].name + ".yaml"))
    for c in candidates:
        if c.is_file():
            return os.path.normpath(str(c)), c
        if c.exists():
            raise loc.error(("extends",), f"extends: {target!r} is a folder, not a model file",
                            "give a model file (.yaml) or the name of a shipped model")
    bare = not given.is_absolute() and len(given.parts) == 1
    if bare:
        try:
            shipped = find_shipped_model(target)
        except InputError as exc:
            raise loc.error(("extends",), exc.message, exc.hint) from None
        if shipped is not None:
            return str(shipped.path), shipped.path
    names = sorted(shipped_models())
    sugg = did_you_mean(Path(target).stem if given.suffix in _MODEL_SUFFIXES else target, names)
    looked = " or ".join(str(c) for c in candidates)
    raise loc.error(("extends",), f"extends: base model {target!r} not found (looked for {looked}"
                    + (", and for a shipped model of that name)" if bare else ")"),
                    "give the path of the base model file relative to this file, or the name of a shipped model: "
                    + ", ".join(names) + (f"; did you mean {sugg!r}?" if sugg else ""))


def _check_is_model(loaded: tuple[dict, Locator], display: str, ploc: Locator) -> None:
    """Refuse a base that is not a model file (a study file, a data sidecar, ...), at the ``extends:`` line."""
    data, bloc = loaded
    if "bushframe" not in data or not ("network" in data or "extends" in data):
        keys = ", ".join(map(str, list(data)[:6]))
        missing = "bushframe:" if "bushframe" not in data else "network:"
        raise ploc.error(("extends",), f"extends: {display} is not a bushframe model file: it has no {missing} key "
                         f"(its keys: {keys})",
                         "extend a model file (bushframe: 1, name:, parameters:, network:, excitation:), e.g. IV-2")
    if data["bushframe"] != 1:
        raise bloc.error(("bushframe",), f"base model {display} has format version {data['bushframe']!r}",
                         "this bushframe reads model-file format version 1")


def _patch_error(exc: ValidationError, data: dict, loc: Locator) -> InputError:
    """A pydantic error of a variant's top level, located, with the allowed keys."""
    err = exc.errors()[0]
    path = tuple(p for p in err["loc"] if not (isinstance(p, str) and p in ("float", "int", "str", "dict[str,any]")))
    kind = err["type"]
    sections = {(): PatchFile, ("network",): NetworkPatch, ("parameters",): ParametersPatch}
    if kind == "extra_forbidden" and path[:-1] in sections:
        key, allowed = path[-1], list(sections[path[:-1]].model_fields)
        sugg = did_you_mean(str(key), allowed)
        hint = f"allowed keys here: {', '.join(allowed)}" + (f"; did you mean {sugg!r}?" if sugg else "")
        if path[:-1] == ("parameters",) and not sugg:
            hint += (f"; in a file with extends:, parameters is a patch: write a new parameter {key} under "
                     f"'add:', a change of the base's {key} under 'change:'")
        if path[:-1] == () and key in ("remove", "replace", "add", "change"):
            hint += f"; {key!r} goes under network: or parameters:"
        return loc.error(path, f"unknown key {key!r} in a variant (a file with extends:)", hint, at_key=True)
    if kind == "missing":
        return loc.error(path[:-1], f"missing required key {path[-1]!r} in a variant (a file with extends:)",
                         f"add '{path[-1]}:'" + (" with the variant's own name" if path[-1] == "name" else ""))
    if path in (("network",), ("parameters",)) and kind in ("model_type", "model_attributes_type"):
        what = ("network: {remove: [name, ...], replace: [element, ...], add: [element, ...]}"
                if path == ("network",) else "parameters: {remove: [name, ...], change: {...}, add: {...}}")
        return loc.error(path, f"in a variant (a file with extends:), {path[0]}: is a patch, not a "
                               f"{'list' if isinstance(data.get(path[0]), list) else 'value'}",
                         f"write {what}; the base's {path[0]} are kept unless removed or replaced")
    if kind in ("list_type",) and len(path) == 2:
        return loc.error(path, f"{'.'.join(map(str, path))}: must be a list of names, got {err.get('input')!r}",
                         f"write {path[1]}: [{err.get('input')}]")
    where = ".".join(str(p) for p in path) or "top level"
    hint = "this bushframe reads model-file format version 1: write 'bushframe: 1'" if path == ("bushframe",) else None
    val = err.get("input")
    return loc.error(path, f"{where}: {err['msg']}" + ("" if isinstance(val, (dict, list)) else f" (got {val!r})"),
                     hint)



# ---------------------------------------------------------------------------
# writing the resolved model
# ---------------------------------------------------------------------------

class _Dumper(yaml.SafeDumper):
    """SafeDumper that quotes every string the bushframe reader would not read back as a string."""


def _represent_str(dumper: yaml.SafeDumper, text: str):
    style = None if reads_as_string(text) else "'"
    return dumper.represent_scalar("tag:yaml.org,2002:str", text, style=style)


_Dumper.add_representer(str, _represent_str)


def _flow(value) -> str:
    """``value`` in YAML flow style on one line."""
    text = yaml.dump([value], Dumper=_Dumper, default_flow_style=True, sort_keys=False, width=1 << 20,
                     allow_unicode=True).strip()
    return text[1:-1]


def _block(key: str, value) -> str:
    return yaml.dump({key: value}, Dumper=_Dumper, default_flow_style=False, sort_keys=False, width=100,
                     allow_unicode=True)


def resolved_model_text(resolved: ResolvedModelFile) -> str:
    """The merged model as a complete model file (YAML text, no ``extends:``).

    Parameters and elements are written one per line (flow style), as in the
    shipped model files. The text loads back to exactly ``resolved.data``
    (checked here).
    """
    lines = []
    if resolved.is_variant:
        chain = " -> ".join(f"{d}" for d, _ in resolved.chain)
        lines.append(f"# Resolved by bushframe from {resolved.chain[0][0]} (extends: {chain}).\n")
        lines.append("# A complete model file: it describes the same model as the variant.\n")
    for key, value in resolved.data.items():
        if key == "parameters" and isinstance(value, dict) and value:
            lines.append("parameters:\n")
            lines += [f"  {_flow(name)}: {_flow(spec)}\n" for name, spec in value.items()]
        elif key == "network" and isinstance(value, list) and value:
            lines.append("network:\n")
            lines += [f"  - {_flow(el)}\n" for el in value]
        elif isinstance(value, dict):
            lines.append(f"{key}: {_flow(value)}\n")
        else:
            lines.append(_block(key, value))
    text = "".join(lines)
    back, _ = load_yaml("<resolved>", text=text)
    if back != resolved.data:  # pragma: no cover - a bug in the writer
        raise RuntimeError("the resolved model text does not load back to the resolved model")
    return text

