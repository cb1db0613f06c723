"""Applying a variant's patch to its base model (``extends:``, see :mod:`bushframe.extends`).

The order is fixed and documented in ``docs/reference/model-file.md``:
elements are removed, replaced in place, then added at the end; parameters
are removed, changed key by key, then added. Every name a patch uses is
checked against the base (unknown element or parameter, duplicate, a name
added that the base already has, a removed parameter still used, a base
parameter left without a user), each with the variant's file and line.
"""
from __future__ import annotations

import copy
from typing import Any

from .errors import InputError
from .schema import ModelFile, NetworkPatch, ParameterModel, ParametersPatch, PatchFile
from .yamlio import Locator, MergedLocator, did_you_mean

__all__ = ["apply_patch"]

_RESERVED = ("name", "type", "description")
_TOP_ORDER = list(ModelFile.model_fields)


def apply_patch(bdata: dict, bloc, raw: dict, ploc: Locator, patch: PatchFile) -> tuple[dict, dict]:
    """The merged mapping of the base ``bdata`` patched by the variant ``raw``, and where each value came from.

    Parameters
    ----------
    bdata : dict
        The base's (resolved) model mapping.
    bloc : Locator or MergedLocator
        Positions of ``bdata``.
    raw : dict
        The variant's mapping as read.
    ploc : Locator
        Positions of ``raw``.
    patch : PatchFile
        ``raw`` validated.

    Returns
    -------
    merged : dict
        What a model file written out in full would contain (no ``extends``).
    mounts : dict
        Merged path prefix -> (locator, path in its file), for :class:`~bushframe.yamlio.MergedLocator`.

    Raises
    ------
    InputError
        A bad patch, at the variant's line.
    """
    if raw["name"] == bdata.get("name"):
        raise ploc.error(("name",), f"the variant has the name of its base, {raw['name']!r}",
                         "give the variant its own name (results and comparisons are labelled by it)")
    mounts: dict[tuple, tuple[Any, tuple]] = {(): (ploc, ())}
    out: dict = {}
    for key in _TOP_ORDER:
        if key == "parameters":
            value = _merge_parameters(bdata, bloc, raw, ploc, patch.parameters, mounts)
        elif key == "network":
            value = _merge_network(bdata, bloc, raw, ploc, patch.network, mounts)
        elif key == "solver":
            value = _merge_solver(bdata, bloc, raw, ploc, mounts)
        elif key in raw:
            value = copy.deepcopy(raw[key])
            mounts[(key,)] = (ploc, (key,))
        elif key in bdata and key != "description":
            value = copy.deepcopy(bdata[key])
            mounts[(key,)] = (bloc, (key,))
        else:
            continue
        if value is not _ABSENT:
            out[key] = value
    _check_parameter_users(out, raw, ploc, bdata, patch, mounts)
    return out, mounts


_ABSENT = object()


def _merge_solver(bdata: dict, bloc, raw: dict, ploc: Locator, mounts: dict):
    if "solver" not in raw:
        if "solver" not in bdata:
            return _ABSENT
        mounts[("solver",)] = (bloc, ("solver",))
        return copy.deepcopy(bdata["solver"])
    mounts[("solver",)] = (ploc, ("solver",))
    base, new = bdata.get("solver"), raw["solver"]
    if not isinstance(base, dict) or not isinstance(new, dict):
        return copy.deepcopy(new)
    out = copy.deepcopy(base)
    for k in base:
        mounts[("solver", k)] = (bloc, ("solver", k))
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            out[k].update(copy.deepcopy(v))
            for sub in v:
                mounts[("solver", k, sub)] = (ploc, ("solver", k, sub))
        else:
            out[k] = copy.deepcopy(v)
            mounts[("solver", k)] = (ploc, ("solver", k))
    return out


def _name_error(ploc: Locator, path: tuple, what: str, name, known: list[str], fix: str) -> InputError:
    sugg = did_you_mean(str(name), known)
    return ploc.error(path, f"{what} {name!r}",
                      (f"did you mean {sugg!r}? " if sugg else "") + fix + f"; the base has: {', '.join(known)}")


def _merge_network(bdata: dict, bloc, raw: dict, ploc: Locator, patch: NetworkPatch, mounts: dict):
    base = bdata.get("network")
    if not isinstance(base, list):  # a broken base: validated (and located) as merged data
        mounts[("network",)] = (bloc, ("network",))
        return copy.deepcopy(base) if "network" in bdata else _ABSENT
    names = {el["name"]: j for j, el in enumerate(base) if isinstance(el, dict) and isinstance(el.get("name"), str)}
    known = list(names)
    removed: dict[str, int] = {}
    for k, name in enumerate(patch.remove):
        path = ("network", "remove", k)
        if name in removed:
            raise ploc.error(path, f"element {name!r} is removed twice (also item {removed[name] + 1} of remove)",
                             "name it once")
        if name not in names:
            raise _name_error(ploc, path, "cannot remove element", name, known,
                              "remove names an element of the base")
        removed[name] = k
    replaced: dict[str, int] = {}
    for k, el in enumerate(patch.replace):
        path = ("network", "replace", k)
        name = _element_name(el, ploc, path, "replace")
        if name in removed:
            raise ploc.error(path + ("name",), f"element {name!r} is both removed (remove item {removed[name] + 1}) "
                             "and replaced", "keep only the replace (it takes the removed element's place)")
        if name in replaced:
            raise ploc.error(path + ("name",), f"element {name!r} is replaced twice", "replace it once")
        if name not in names:
            raise _name_error(ploc, path + ("name",), "cannot replace element", name, known,
                              "replace takes the name of a base element; to add a new element put it under 'add:'")
        replaced[name] = k
    out: list = []
    for j, el in enumerate(base):
        name = el.get("name") if isinstance(el, dict) else None
        if name in removed:
            continue
        if name in replaced:
            mounts[("network", len(out))] = (ploc, ("network", "replace", replaced[name]))
            out.append(copy.deepcopy(patch.replace[replaced[name]]))
        else:
            mounts[("network", len(out))] = (bloc, ("network", j))
            out.append(copy.deepcopy(el))
    added: dict[str, int] = {}
    for k, el in enumerate(patch.add):
        path = ("network", "add", k)
        name = _element_name(el, ploc, path, "add")
        if name in names and name not in removed:
            file, line, _ = bloc.place(("network", names[name]))
            raise ploc.error(path + ("name",), f"cannot add element {name!r}: the base has an element of that name "
                             f"({file}:{line})", f"to change it, put it under 'replace:'; to add another element, "
                                                 f"give it a new name (not one of {', '.join(known)})")
        if name in added:
            raise ploc.error(path + ("name",), f"element {name!r} is added twice (also add item {added[name] + 1})",
                             "element names must be unique")
        added[name] = k
        mounts[("network", len(out))] = (ploc, path)
        out.append(copy.deepcopy(el))
    mounts[("network",)] = (ploc, ("network",)) if "network" in raw else (bloc, ("network",))
    return out


def _element_name(el: dict, ploc: Locator, path: tuple, section: str) -> str:
    name = el.get("name")
    if not isinstance(name, str) or not name:
        raise ploc.error(path, f"an element under {section}: has no name" if name is None else
                         f"element name must be a non-empty string, got {name!r}",
                         "every element needs 'name:' (and 'type:', its ports and parameters)")
    return name


def _merge_parameters(bdata: dict, bloc, raw: dict, ploc: Locator, patch: ParametersPatch, mounts: dict):
    base = bdata.get("parameters", {})
    if not isinstance(base, dict):  # a broken base: validated (and located) as merged data
        mounts[("parameters",)] = (bloc, ("parameters",))
        return copy.deepcopy(base)
    known = list(base)
    removed: dict[str, int] = {}
    for k, name in enumerate(patch.remove):
        path = ("parameters", "remove", k)
        if name in removed:
            raise ploc.error(path, f"parameter {name!r} is removed twice", "name it once")
        if name not in base:
            raise _name_error(ploc, path, "cannot remove parameter", name, known,
                              "remove names a parameter of the base")
        removed[name] = k
    out: dict = {}
    for name, spec in base.items():
        if name in removed:
            continue
        out[name] = copy.deepcopy(spec)
        mounts[("parameters", name)] = (bloc, ("parameters", name))
    for name in patch.change:
        path = ("parameters", "change", name)
        if name in removed:
            raise ploc.error(path, f"parameter {name!r} is both removed and changed", "keep one of the two")
        if name not in base:
            raise _name_error(ploc, path, "cannot change parameter", name, known,
                              "change takes the name of a base parameter; to add a new parameter put it under 'add:'")
        out[name] = _changed_parameter(name, base[name], raw["parameters"]["change"][name], bloc, ploc, mounts)
    for name, spec in patch.add.items():
        path = ("parameters", "add", name)
        if name in base and name not in removed:
            file, line, _ = bloc.place(("parameters", name))
            raise ploc.error(path, f"cannot add parameter {name!r}: the base defines it ({file}:{line})",
                             f"to change it, put it under 'change:' (e.g. change: {{{name}: {{value: ...}}}}); "
                             "to add another parameter, give it a new name")
        out[name] = copy.deepcopy(raw["parameters"]["add"][name])
        mounts[("parameters", name)] = (ploc, path)
    mounts[("parameters",)] = (ploc, ("parameters",)) if "parameters" in raw else (bloc, ("parameters",))
    return out


def _bare_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _changed_parameter(name: str, base_spec, change, bloc, ploc: Locator, mounts: dict) -> dict:
    """The base parameter ``name`` with the keys of ``change`` set; positions mounted key by key."""
    from .units import parse_unit

    path = ("parameters", "change", name)
    merged = copy.deepcopy(base_spec) if isinstance(base_spec, dict) else {"value": copy.deepcopy(base_spec)}
    for key in merged:
        mounts[("parameters", name, key)] = (bloc, ("parameters", name) + ((key,) if isinstance(base_spec, dict)
                                                                         else ()))
    mounts[("parameters", name)] = (ploc, path)
    unit = merged.get("unit")
    if not isinstance(change, dict):
        try:
            factor = parse_unit(unit).factor if isinstance(unit, str) else 1.0
        except InputError:
            factor = 1.0  # a bad base unit is reported (at the base's line) when the merged file is validated
        if _bare_number(change) and abs(factor - 1.0) > 1e-12:
            raise ploc.error(path, f"bare number {change!r} for {name!r}, whose base gives unit {unit!r}: is it SI "
                             f"or {unit}?", f"write it with its unit, e.g. '{change!r} {unit}', or as "
                                            f"{{value: {change!r}}} (in {unit})")
        change, scalar = {"value": change}, True
    else:
        scalar = False
    allowed = list(ParameterModel.model_fields)
    for key in change:
        if key not in allowed:
            sugg = did_you_mean(str(key), allowed)
            raise ploc.error(path + (key,), f"unknown key {key!r} in the change of parameter {name!r}",
                             f"allowed keys: {', '.join(allowed)}" + (f"; did you mean {sugg!r}?" if sugg else ""),
                             at_key=True)
    if "unit" in change and change["unit"] != unit:
        stale = [k for k in ("value", "min", "max") if k in merged and k not in change
                 and _bare_number(merged[k]) and merged[k] != 0]
        table = merged.get("by_amplitude")
        if "by_amplitude" not in change and "value" not in change and isinstance(table, dict) \
                and any(_bare_number(v) for v in table.values()):
            stale.append("by_amplitude")
        if stale:
            raise ploc.error(path + ("unit",), f"changing the unit of {name!r} from {unit!r} to {change['unit']!r} "
                             f"would read the base's bare number(s) of {', '.join(stale)} in the new unit",
                             f"give {', '.join(stale)} again under change: in {change['unit']}, or keep the unit")
    if "value" in change:
        merged.pop("by_amplitude", None)
    if "by_amplitude" in change:
        merged.pop("value", None)
    for key, val in change.items():
        merged[key] = copy.deepcopy(val)
        mounts[("parameters", name, key)] = (ploc, path if scalar else path + (key,))
    return merged


def _references(el) -> dict[str, str]:
    """Element key -> parameter name, for every key of ``el`` naming a parameter."""
    if not isinstance(el, dict):
        return {}
    return {k: v.strip() for k, v in el.items()
            if k not in _RESERVED and isinstance(v, str) and v.strip().isidentifier()}


def _check_parameter_users(out: dict, raw: dict, ploc: Locator, bdata: dict, patch: PatchFile,
                           mounts: dict) -> None:
    """No removed parameter is still used; no base parameter loses its last user without being removed."""
    elements = out.get("network") if isinstance(out.get("network"), list) else []
    users: dict[str, list[tuple[int, str]]] = {}
    for i, el in enumerate(elements):
        for key, ref in _references(el).items():
            users.setdefault(ref, []).append((i, key))
    merged = MergedLocator(ploc.file, mounts)
    for k, name in enumerate(patch.parameters.remove):
        if name in users:
            i, key = users[name][0]
            raise ploc.error(("parameters", "remove", k), f"parameter {name!r} is removed, but element "
                             f"{elements[i]['name']!r} ({_at(merged, ('network', i))}) still uses it as {key!r}",
                             "remove or replace that element too (network: remove: / replace:), or keep the "
                             "parameter")
    base_users = {ref for el in (bdata.get("network") or []) for ref in _references(el).values()}
    params = out.get("parameters") if isinstance(out.get("parameters"), dict) else {}
    orphans = [p for p in params if p in base_users and p not in users and p not in patch.parameters.add]
    if orphans:
        where = ("network",) if "network" in raw else ("parameters",)
        raise ploc.error(where, f"after this patch no element uses the base parameter(s) {', '.join(orphans)}",
                         f"remove them too: parameters: {{remove: [{', '.join(orphans)}]}} (a parameter no element "
                         "uses cannot be fitted)", at_key=True)


def _at(loc, path: tuple) -> str:
    file, line, _ = loc.place(path)
    return f"{file}:{line}"
