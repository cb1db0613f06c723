"""Plugin discovery through entry-point groups: ``bushframe.elements`` and ``bushframe.solvers``.

Built-in plugins and third-party ones are found the same way: each
distribution lists ``name = "module:Class"`` under
``[project.entry-points."bushframe.elements"]`` (element types) or
``[project.entry-points."bushframe.solvers"]`` (steady-state solvers).
Entry points are read lazily; a plugin is imported the first time its name
is asked for. A plugin that fails to import, or that was written for another
contract version, gets a :class:`~bushframe.errors.PluginError` naming it,
and never affects the others.
"""
from __future__ import annotations

import importlib.metadata as md
from dataclasses import dataclass

from .element import CONTRACT_VERSION, ROLES, Element
from .errors import PluginError

__all__ = ["GROUP", "SOLVER_GROUP", "ElementInfo", "Registry", "registry", "solvers", "get_element_class",
           "get_solver_class", "available"]

#: The entry-point group every element plugin registers in.
GROUP = "bushframe.elements"
#: The entry-point group every steady-state solver registers in.
SOLVER_GROUP = "bushframe.solvers"


@dataclass
class ElementInfo:
    """What a registry knows of one plugin (element type or solver) before importing it."""

    name: str
    target: str  #: ``module:Class``
    distribution: str  #: the distribution that provides it
    entry_point: md.EntryPoint | None = None
    cls: type[Element] | None = None
    error: str | None = None


class Registry:
    """Lazy map of plugin names to plugin classes, read from one entry-point group.

    Parameters
    ----------
    group : str
        The entry-point group.
    kind : str
        What the plugins are, for messages (``element type``, ``solver``).
    check : callable
        ``check(obj, name, origin)`` raising PluginError when a loaded object breaks the contract.
    """

    def __init__(self, group: str = GROUP, kind: str = "element type", check=None) -> None:
        self.group = group
        self.kind = kind
        self.plugin = "element plugin" if group == GROUP else f"{kind} plugin"
        self._check = check or _check_class
        self._infos: dict[str, ElementInfo] | None = None

    def _scan(self) -> dict[str, ElementInfo]:
        if self._infos is None:
            infos: dict[str, ElementInfo] = {}
            for ep in md.entry_points(group=self.group):
                dist = getattr(ep, "dist", None)
                dist_name = dist.metadata["Name"] if dist is not None else "?"
                if ep.name in infos and infos[ep.name].target != ep.value:
                    prev = infos[ep.name]
                    infos[ep.name].error = (
                        f"{self.kind} {ep.name!r} is registered twice: by {prev.distribution} "
                        f"({prev.target}) and by {dist_name} ({ep.value}); uninstall one")
                    continue
                infos[ep.name] = ElementInfo(ep.name, ep.value, dist_name, ep)
            self._infos = infos
        return self._infos

    def refresh(self) -> None:
        """Forget what was scanned (after installing a plugin at run time)."""
        self._infos = None

    def add(self, cls: type[Element], *, origin: str = "runtime") -> None:
        """Register a class directly (tests and notebooks; model files cannot do this)."""
        name = getattr(cls, "type_name", None) or getattr(cls, "name", "")
        self._check(cls, name, origin)
        self._scan()[name] = ElementInfo(name, f"{cls.__module__}:{cls.__qualname__}", origin, None, cls)

    def remove(self, name: str) -> None:
        """Unregister a type added with :meth:`add`."""
        self._scan().pop(name, None)

    def names(self) -> list[str]:
        """Sorted names of all registered plugins (imports nothing)."""
        return sorted(self._scan())

    def info(self, name: str) -> ElementInfo:
        """What is known of plugin ``name`` (its entry point, distribution, load error)."""
        infos = self._scan()
        if name not in infos:
            raise KeyError(name)
        return infos[name]

    def get(self, name: str) -> type[Element]:
        """The class registered as ``name``.

        Raises
        ------
        KeyError
            Unknown name (the message lists the known ones).
        PluginError
            The plugin failed to import or breaks the contract.
        """
        infos = self._scan()
        if name not in infos:
            raise KeyError(f"unknown {self.kind} {name!r}; installed: {', '.join(sorted(infos))}")
        info = infos[name]
        if info.cls is None and info.error is None:
            try:
                obj = info.entry_point.load()
            except Exception as exc:  # any import failure of a plugin is contained
                info.error = (f"{self.plugin} {name!r} ({info.target}, from {info.distribution}) "
                              f"failed to import: {type(exc).__name__}: {exc}")
            else:
                try:
                    self._check(obj, name, info.distribution)
                    info.cls = obj
                except PluginError as exc:
                    info.error = str(exc)
        if info.error:
            raise PluginError(info.error)
        return info.cls

    def load_all(self) -> dict[str, type | PluginError]:
        """Import every plugin; map each name to its class or to its error."""
        out: dict[str, type[Element] | PluginError] = {}
        for name in self.names():
            try:
                out[name] = self.get(name)
            except PluginError as exc:
                out[name] = exc
        return out


def _check_class(obj, name: str, origin: str) -> None:
    if not (isinstance(obj, type) and issubclass(obj, Element)):
        raise PluginError(f"element plugin {name!r} from {origin} is not a bushframe Element subclass")
    if obj.role not in ROLES:
        raise PluginError(f"element plugin {name!r} from {origin} has no role; derive from one of "
                          f"{', '.join(c.__name__ for c in ROLES.values())}")
    version = getattr(obj, "contract_version", None)
    if version != CONTRACT_VERSION:
        raise PluginError(f"element plugin {name!r} from {origin} was written for element contract "
                          f"version {version}, this bushframe implements version {CONTRACT_VERSION}; "
                          f"upgrade the plugin or bushframe")
    if obj.type_name != name:
        raise PluginError(f"element plugin registered as {name!r} from {origin} declares "
                          f"type_name {obj.type_name!r}; they must match")
    names = [p.name for p in obj.parameters]
    if len(set(names)) != len(names):
        raise PluginError(f"element plugin {name!r} from {origin} declares a parameter twice")
    if obj.fractional is not None and obj.fractional not in names:
        raise PluginError(f"element plugin {name!r}: fractional order parameter {obj.fractional!r} "
                          f"is not among its parameters")


def _check_solver_class(obj, name: str, origin: str) -> None:
    from .solvers.base import Solver, SolverSettings  # noqa: PLC0415

    if not (isinstance(obj, type) and issubclass(obj, Solver)):
        raise PluginError(f"solver plugin {name!r} from {origin} is not a bushframe Solver subclass "
                          "(bushframe.solvers.base.Solver)")
    if getattr(obj, "contract_version", None) != 1:
        raise PluginError(f"solver plugin {name!r} from {origin} was written for solver contract version "
                          f"{getattr(obj, 'contract_version', None)}, this bushframe implements version 1")
    if obj.name != name:
        raise PluginError(f"solver plugin registered as {name!r} from {origin} declares name {obj.name!r}; "
                          "they must match")
    if not (isinstance(obj.Settings, type) and issubclass(obj.Settings, SolverSettings)):
        raise PluginError(f"solver plugin {name!r} from {origin}: Settings must be a SolverSettings dataclass")


#: The process-wide element registry.
registry = Registry(GROUP, "element type", _check_class)
#: The process-wide solver registry.
solvers = Registry(SOLVER_GROUP, "solver", _check_solver_class)


def get_element_class(name: str) -> type[Element]:
    """Shortcut for ``registry.get(name)``."""
    return registry.get(name)


def get_solver_class(name: str) -> type:
    """Shortcut for ``solvers.get(name)``."""
    return solvers.get(name)


def available() -> list[str]:
    """Names of all installed element types."""
    return registry.names()
