"""Networks of elements: nodes, element instances, parameter bindings, topology checks.

A :class:`Network` is what a model file describes once its element types are
resolved through the registry. It knows nothing of any particular bushing:
nodes are names, elements are plugin instances bound to parameters.

Reserved node name: ``ground`` is the datum of both domains (zero
displacement for mechanical ports, zero pressure for hydraulic ports). The
excitation node is the mechanical node driven by ``x(t) = (x_a/2) sin(2 pi f t)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .element import Element
from .errors import NetworkError
from .parameters import Parameters

__all__ = ["GROUND", "ElementInstance", "Network"]

GROUND = "ground"


@dataclass
class ElementInstance:
    """One element of a network.

    Attributes
    ----------
    name : str
        Unique element name.
    element : Element
        The plugin instance.
    ports : dict of str to tuple of str
        Port group (``between``, ``mechanical``, ``hydraulic``) -> ``(a, b)`` node names.
    bindings : dict of str to str or float
        Element parameter -> model parameter name, or a fixed SI value.
    path : tuple
        Location in the model file (for error messages).
    """

    name: str
    element: Element
    ports: dict[str, tuple[str, str]]
    bindings: dict[str, str | float]
    path: tuple = ()

    @property
    def type_name(self) -> str:
        return self.element.type_name

    @property
    def role(self) -> str:
        return self.element.role

    def nodes(self, domain: str | None = None) -> list[str]:
        out = []
        for group, (a, b) in self.ports.items():
            if domain is None or type(self.element).port_groups[group] == domain:
                out += [a, b]
        return out

    def resolve(self, values: dict[str, np.ndarray], shape) -> dict[str, np.ndarray]:
        """Element parameter values from batch parameter values (name -> (B,))."""
        out = {}
        for k, b in self.bindings.items():
            out[k] = values[b] if isinstance(b, str) else np.full(shape, float(b))
        return out


@dataclass
class Network:
    """A validated network of elements with its parameters.

    Attributes
    ----------
    name : str
        Model name (``IV-1``).
    elements : list of ElementInstance
    parameters : Parameters
    excitation : str
        The driven mechanical node.
    description : str
    options : dict
        Model-level options from the file (solver defaults, pressure datum).
    source : str
        File name the network came from (for messages), or ``<python>``.
    locate : callable, optional
        ``locate(path, message, hint) -> InputError`` placing an error in the source file.
    """

    name: str
    elements: list[ElementInstance]
    parameters: Parameters
    excitation: str
    description: str = ""
    options: dict = field(default_factory=dict)
    source: str = "<python>"
    locate: Callable | None = None

    # ------------------------------------------------------------------
    def error(self, path: tuple, message: str, hint: str | None = None) -> Exception:
        if self.locate is not None:
            return self.locate(path, message, hint)
        return NetworkError(message + (f"\n  hint: {hint}" if hint else ""))

    def node_domains(self) -> dict[str, str]:
        """Node name -> domain, checking that no node is used in two domains."""
        doms: dict[str, str] = {}
        first: dict[str, ElementInstance] = {}
        for el in self.elements:
            groups = type(el.element).port_groups
            for group, (a, b) in el.ports.items():
                dom = groups[group]
                for n in (a, b):
                    if n == GROUND:
                        continue
                    if n in doms and doms[n] != dom:
                        raise self.error(el.path + (group,),
                                         f"node {n!r} is used as a {dom} node by element {el.name!r} "
                                         f"but as a {doms[n]} node by element {first[n].name!r}",
                                         "a node belongs to one domain: mechanical (displacement, force) "
                                         "or hydraulic (pressure, flow); rename one of them")
                    doms.setdefault(n, dom)
                    first.setdefault(n, el)
        return doms

    def is_linear(self) -> bool:
        """Whether every element's time law is linear."""
        return all(type(e.element).linear for e in self.elements)

    def validate(self) -> None:
        """Topology checks: excitation node, self-loops, floating parts."""
        doms = self.node_domains()
        if self.excitation == GROUND:
            raise self.error(("excitation",), "the excitation node cannot be 'ground'",
                             "name the mechanical node the displacement drives, e.g. 'sleeve'")
        if self.excitation not in doms:
            raise self.error(("excitation",), f"excitation node {self.excitation!r} is not a port of any element",
                             f"known nodes: {', '.join(sorted(doms)) or '(none)'}")
        if doms[self.excitation] != "mechanical":
            raise self.error(("excitation",), f"excitation node {self.excitation!r} is a hydraulic node",
                             "the excitation is a displacement: name a mechanical node")
        for el in self.elements:
            for group, (a, b) in el.ports.items():
                if a == b:
                    raise self.error(el.path + (group,), f"element {el.name!r} connects node {a!r} to itself",
                                     "an element joins two different nodes")
        # connectivity: every node must reach ground or the excitation through elements
        adj: dict[str, set[str]] = {n: set() for n in doms}
        adj[GROUND] = set()
        for el in self.elements:
            ns = el.nodes()
            for n in ns:
                adj.setdefault(n, set()).update(m for m in ns if m != n)
        seen = {GROUND, self.excitation}
        stack = [GROUND, self.excitation]
        while stack:
            n = stack.pop()
            for m in adj.get(n, ()):
                if m not in seen:
                    seen.add(m)
                    stack.append(m)
        floating = sorted(set(doms) - seen)
        if floating:
            users = [el for el in self.elements if set(el.nodes()) & set(floating)]
            path = users[0].path if users else ()
            raise self.error(path, f"floating node(s) {', '.join(map(repr, floating))}: not connected to "
                             f"'ground' or to the excitation node {self.excitation!r}",
                             "connect them through an element, or check the node names for typos")
        # dead ends: a node with a single element port carries no force or flow through that element
        uses: dict[str, list[tuple[ElementInstance, str]]] = {}
        for el in self.elements:
            for group, (a, b) in el.ports.items():
                for n in (a, b):
                    if n != GROUND:
                        uses.setdefault(n, []).append((el, group))
        for n, users in uses.items():
            if len(users) == 1 and n != self.excitation:
                el, group = users[0]
                others = [m for m in uses if m != n]
                from .yamlio import did_you_mean  # noqa: PLC0415
                sugg = did_you_mean(n, others)
                raise self.error(el.path + (group,),
                                 f"node {n!r} is joined only to element {el.name!r}: nothing else is attached "
                                 f"to it, so the element carries no {'force' if doms.get(n) == 'mechanical' else 'flow'}",
                                 (f"did you mean {sugg!r}? " if sugg else "")
                                 + "connect the node to a second element, or name 'ground' if it is the datum")
        self._check_inertance_loops()

    def _check_inertance_loops(self) -> None:
        """Refuse a closed loop made of inertances alone.

        Around such a loop the pressures cancel, so ``sum I_k dq_k/dt = 0``:
        the circulating flow ``sum I_k q_k`` is conserved, undamped and not
        determined by the excitation (the periodic steady state is not unique).
        Every real track has a resistance in series.
        """
        from .element import InertanceElement  # noqa: PLC0415

        parent: dict[str, str] = {}

        def root(n: str) -> str:
            parent.setdefault(n, n)
            while parent[n] != n:
                parent[n] = parent[parent[n]]
                n = parent[n]
            return n

        inert = [el for el in self.elements if isinstance(el.element, InertanceElement)]
        edges: list[tuple[ElementInstance, str, str]] = []
        for el in inert:
            for group, (a, b) in el.ports.items():
                edges.append((el, a, b))
                ra, rb = root(a), root(b)
                if ra != rb:
                    parent[ra] = rb
                    continue
                # the loop: the path a .. b through the inertances seen so far, plus this one
                loop = _tree_path([(e, x, y) for e, x, y in edges[:-1]], a, b) + [el.name]
                raise self.error(el.path + (group,),
                                 f"inertances {', '.join(map(repr, loop))} form a closed loop of inertances alone: "
                                 f"the flow circulating around it is undamped and not determined by the excitation",
                                 "put the track's resistance in series in the loop (a resistance element "
                                 "between an inertance and the next node), or merge "
                                 "parallel inertances into one")


def _tree_path(edges: list, a: str, b: str) -> list[str]:
    """Element names on the path from node ``a`` to node ``b`` through ``edges`` (a forest)."""
    adj: dict[str, list[tuple[str, str]]] = {}
    for el, x, y in edges:
        adj.setdefault(x, []).append((y, el.name))
        adj.setdefault(y, []).append((x, el.name))
    prev: dict[str, tuple[str, str] | None] = {a: None}
    stack = [a]
    while stack:
        n = stack.pop()
        for m, name in adj.get(n, ()):
            if m not in prev:
                prev[m] = (n, name)
                stack.append(m)
    names: list[str] = []
    n = b
    while prev.get(n) is not None:
        n, name = prev[n]
        names.append(name)
    return names[::-1]
