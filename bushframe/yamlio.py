"""Safe YAML reading that remembers where every value came from.

:func:`load_yaml` composes the document with a :class:`yaml.SafeLoader`
subclass and builds plain Python data itself (dict, list, str, int, float,
bool, None), recording the 1-based line and column of every value and every
mapping key in a :class:`Locator`, so later checks can report
``file:line:column``.

Scalars follow the YAML 1.2 core schema rather than PyYAML's YAML 1.1:
``8.0e4`` and ``1e3`` are floats, only ``true``/``false`` are booleans
(``yes``, ``no``, ``on``, ``off`` stay strings); ``1:30``, ``010`` and dates
stay strings. Tags other than the standard str/int/float/bool/null/seq/map ones,
merge keys (``<<``), recursive aliases and duplicate keys are errors.
"""
from __future__ import annotations

import difflib
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import yaml

from .errors import InputError

__all__ = ["MAX_YAML_BYTES", "Locator", "MergedLocator", "did_you_mean", "load_yaml", "read_text", "reads_as_string"]

MAX_YAML_BYTES = 5 * 1024 * 1024
"""Largest YAML input accepted [bytes] (5 MB)."""

_TAG = "tag:yaml.org,2002:"
_ALLOWED_TAGS = {_TAG + t for t in ("str", "int", "float", "bool", "null", "seq", "map")}


class _SafeLoader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 core-schema booleans, integers and floats."""


_REPLACED = {_TAG + t for t in ("bool", "int", "float", "timestamp")}
_SafeLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in _REPLACED]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_SafeLoader.add_implicit_resolver(
    _TAG + "bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))
_SafeLoader.add_implicit_resolver(
    _TAG + "int", re.compile(r"^(?:[-+]?(?:0|[1-9][0-9]*)|0x[0-9a-fA-F]+|0o[0-7]+)$"),
    list("-+0123456789"))
_SafeLoader.add_implicit_resolver(
    _TAG + "float", re.compile(r"^(?:[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
                               r"|[-+]?[0-9]+[eE][-+]?[0-9]+"
                               r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+0123456789."))


def _position(node: yaml.Node) -> tuple[int, int]:
    return node.start_mark.line + 1, node.start_mark.column + 1


@dataclass(frozen=True)
class Locator:
    """Positions of the values and keys of one loaded YAML document.

    Parameters
    ----------
    file : str
        Display name of the document (used in error messages).
    values, keys : dict
        Path tuple -> 1-based (line, column) of the value, resp. of the
        mapping key that ends the path. Filled by :func:`load_yaml`.
    """

    file: str
    values: dict[tuple, tuple[int, int]] = field(default_factory=dict, repr=False)
    keys: dict[tuple, tuple[int, int]] = field(default_factory=dict, repr=False)

    def where(self, path: Iterable = ()) -> tuple[int, int] | None:
        """(line, column) of the value at ``path``, or of its deepest existing prefix.

        Returns None only if the locator knows no position at all.
        """
        path = tuple(path)
        for n in range(len(path), -1, -1):
            if path[:n] in self.values:
                return self.values[path[:n]]
        return None

    def place(self, path: Iterable = ()) -> tuple[str, int | None, int | None]:
        """(file, line, column) of the value at ``path`` (as :meth:`where`; line and column None if unknown)."""
        pos = self.where(path)
        return (self.file,) + (pos if pos else (None, None))

    def key_position(self, path: Iterable) -> tuple[int, int] | None:
        """(line, column) of the mapping key ending ``path`` (else as :meth:`where`)."""
        path = tuple(path)
        return self.keys.get(path) or self.where(path)

    def error(self, path: Iterable, message: str, hint: str | None = None, *,
              at_key: bool = False) -> InputError:
        """An :class:`InputError` located at ``path`` (at its key if ``at_key``)."""
        pos = self.key_position(path) if at_key else self.where(path)
        line, column = pos if pos else (None, None)
        return InputError(message, file=self.file, line=line, column=column, hint=hint)


def read_text(path: str | os.PathLike, *, limit: int | None = MAX_YAML_BYTES) -> str:
    """Read a UTF-8 text file (a BOM is dropped), with user-facing errors.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    limit : int or None
        Largest accepted size [bytes]; None for no limit.
    """
    name = os.fspath(path)
    try:
        size = os.path.getsize(name)
        if limit is not None and size > limit:
            raise InputError(f"file is too large ({size / 1e6:.1f} MB)", file=name,
                             hint=f"bushframe reads files of at most {limit / 2**20:g} MB")
        with open(name, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise InputError("file not found", file=name) from None
    except IsADirectoryError:
        raise InputError("is a directory, not a file", file=name) from None
    except OSError as exc:
        raise InputError(f"cannot read file: {exc.strerror or exc}", file=name) from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise InputError(f"not UTF-8 text (byte {raw[exc.start]:#04x})", file=name, line=line,
                         hint="save the file as UTF-8") from None


class _Builder:
    """Turns composed YAML nodes into plain data, recording positions."""

    def __init__(self, loader: _SafeLoader, file: str):
        self.loader, self.file = loader, file
        self.values: dict[tuple, tuple[int, int]] = {}
        self.keys: dict[tuple, tuple[int, int]] = {}
        self.done: dict[int, object] = {}   # id(node) -> object, so aliases share it
        self.active: set[int] = set()

    def error(self, node: yaml.Node, message: str, hint: str | None = None) -> InputError:
        line, column = _position(node)
        return InputError(message, file=self.file, line=line, column=column, hint=hint)

    def build(self, node: yaml.Node, path: tuple) -> object:
        self.values.setdefault(path, _position(node))
        if id(node) in self.done:
            return self.done[id(node)]
        if id(node) in self.active:
            raise self.error(node, "recursive alias: a value contains itself")
        self.check_tag(node)
        self.active.add(id(node))
        if isinstance(node, yaml.MappingNode):
            obj: object = self.mapping(node, path)
        elif isinstance(node, yaml.SequenceNode):
            obj = [self.build(child, path + (i,)) for i, child in enumerate(node.value)]
        else:
            obj = self.scalar(node)
        self.active.discard(id(node))
        self.done[id(node)] = obj
        return obj

    def check_tag(self, node: yaml.Node) -> None:
        if node.tag not in _ALLOWED_TAGS:
            tag = node.tag.replace(_TAG, "!!")
            raise self.error(node, f"YAML tag '{tag}' is not allowed",
                             hint="bushframe reads plain YAML: strings, numbers, booleans, "
                                  "null, lists and mappings; remove the tag")

    def scalar(self, node: yaml.ScalarNode) -> object:
        try:
            return self.loader.construct_object(node)
        except (ValueError, KeyError, yaml.YAMLError):
            kind = node.tag.replace(_TAG, "")
            raise self.error(node, f"cannot read {node.value!r} as {kind}") from None

    def mapping(self, node: yaml.MappingNode, path: tuple) -> dict:
        out: dict = {}
        first_line: dict = {}
        for key_node, value_node in node.value:
            if key_node.tag == _TAG + "merge":
                raise self.error(key_node, "merge keys '<<' are not supported",
                                 hint="write the keys out in full")
            if not isinstance(key_node, yaml.ScalarNode):
                raise self.error(key_node, "a mapping key must be a plain value, "
                                           "not a list or mapping")
            self.check_tag(key_node)
            key = self.scalar(key_node)
            line = key_node.start_mark.line + 1
            if key in out:
                raise self.error(key_node, f"duplicate key {key!r}: first at line "
                                 f"{first_line[key]}, again at line {line}",
                                 hint="each key may appear only once in a mapping")
            first_line[key] = line
            self.keys[path + (key,)] = _position(key_node)
            out[key] = self.build(value_node, path + (key,))
        return out


def _syntax_error(exc: yaml.MarkedYAMLError, file: str) -> InputError:
    mark = exc.problem_mark or exc.context_mark
    message = "invalid YAML: " + ", ".join(p for p in (exc.context, exc.problem) if p)
    hint = "indent with spaces, not tabs" if "\\t" in message else None
    return InputError(message, file=file, line=mark.line + 1 if mark else None,
                      column=mark.column + 1 if mark else None, hint=hint)


def load_yaml(source: str | os.PathLike, *, text: str | None = None) -> tuple[object, Locator]:
    """Load one YAML document whose top level is a mapping.

    Parameters
    ----------
    source : str or os.PathLike
        The file to read, or only the display name if ``text`` is given.
    text : str, optional
        The YAML text itself.

    Returns
    -------
    data : dict
        Plain data (dict, list, str, int, float, bool, None).
    locator : Locator
        Positions of the values and keys in ``data``.

    Raises
    ------
    InputError
        Missing, too large or non-UTF-8 file; YAML syntax error; disallowed
        tag; duplicate key; empty document; top level not a mapping.
    """
    name = os.fspath(source)
    if text is None:
        text = read_text(name)
    elif len(text.encode("utf-8", "surrogatepass")) > MAX_YAML_BYTES:
        raise InputError("YAML text is too large", file=name, hint="at most 5 MB is read")
    try:
        loader = _SafeLoader(text)
    except yaml.reader.ReaderError as exc:  # control characters are checked when the reader starts
        pos = int(getattr(exc, "position", 0) or 0)
        line = text.count("\n", 0, pos) + 1
        column = pos - (text.rfind("\n", 0, pos) + 1) + 1
        code = exc.character if isinstance(exc.character, int) else ord(str(exc.character)[:1] or "?")
        raise InputError(f"invalid YAML: character U+{code:04X} is not allowed", file=name, line=line,
                         column=column, hint="remove the control character (a YAML file is printable text)") from None
    try:
        try:
            root = loader.get_single_node()
        except yaml.MarkedYAMLError as exc:
            raise _syntax_error(exc, name) from None
        except yaml.YAMLError as exc:
            raise InputError(f"invalid YAML: {exc}", file=name) from None
        if root is None or (isinstance(root, yaml.ScalarNode) and root.tag == _TAG + "null"
                            and root.value == ""):
            raise InputError("the YAML document is empty", file=name,
                             hint="a bushframe file is a mapping such as 'key: value'")
        if not isinstance(root, yaml.MappingNode):
            kind = "list" if isinstance(root, yaml.SequenceNode) else "single value"
            line, column = _position(root)
            raise InputError(f"the top level must be a mapping of keys to values, not a {kind}",
                             file=name, line=line, column=column,
                             hint="write 'key: value' lines at the top level")
        builder = _Builder(loader, name)
        data = builder.build(root, ())
    finally:
        loader.dispose()
    return data, Locator(name, builder.values, builder.keys)


def reads_as_string(text: str) -> bool:
    """Whether the plain (unquoted) scalar ``text`` loads as a string with :func:`load_yaml`.

    A writer of YAML must quote a string for which this is False (``1e3``,
    ``0o17``, ``true``), or it would be read back as a number or boolean.
    """
    return _SafeLoader.resolve(_SafeLoader, yaml.ScalarNode, text, (True, False)) == _TAG + "str"


def did_you_mean(word: object, candidates: Iterable) -> str | None:
    """The candidate closest to ``word`` (case-insensitive match first), or None.

    Use it in "unknown key/element/parameter" messages.
    """
    names = [str(c) for c in candidates]
    word = str(word)
    for name in names:
        if name.lower() == word.lower():
            return name
    close = difflib.get_close_matches(word, names, n=1, cutoff=0.6)
    return close[0] if close else None


class MergedLocator:
    """Positions in a merged model mapping, each in the file it came from.

    It has the interface of :class:`~bushframe.yamlio.Locator` (``file``,
    ``where``, ``place``, ``key_position``, ``error``). ``mounts`` maps a path
    of the merged mapping to ``(locator, path in that locator's file)``; a
    path is placed through its longest mounted prefix.

    Parameters
    ----------
    file : str
        The variant's file (display name): the model's ``source``.
    mounts : dict
        Merged path prefix -> (Locator or MergedLocator, path there). ``()`` must be mounted.
    """

    def __init__(self, file: str, mounts: dict[tuple, tuple[Any, tuple]]):
        self.file = file
        self.mounts = mounts

    def _target(self, path: Iterable) -> tuple[Any, tuple]:
        path = tuple(path)
        for n in range(len(path), -1, -1):
            hit = self.mounts.get(path[:n])
            if hit is not None:
                return hit[0], hit[1] + path[n:]
        raise KeyError(path)  # pragma: no cover - () is always mounted

    def place(self, path: Iterable = ()) -> tuple[str, int | None, int | None]:
        """(file, line, column) of the value at ``path``."""
        loc, sub = self._target(path)
        return loc.place(sub)

    def where(self, path: Iterable = ()) -> tuple[int, int] | None:
        """(line, column) of the value at ``path`` in the file :meth:`place` names."""
        _, line, col = self.place(path)
        return None if line is None else (line, col)

    def key_position(self, path: Iterable) -> tuple[int, int] | None:
        """(line, column) of the key ending ``path`` in its file."""
        loc, sub = self._target(path)
        return loc.key_position(sub)

    def error(self, path: Iterable, message: str, hint: str | None = None, *,
              at_key: bool = False) -> InputError:
        """An :class:`InputError` placed in the file ``path`` came from (a base's line says so in the hint)."""
        loc, sub = self._target(path)
        exc = loc.error(sub, message, hint, at_key=at_key)
        if exc.file != self.file and "extends" not in (exc.hint or ""):
            note = f"this is in a base model of {self.file} (extends:)"
            exc = InputError(exc.message, file=exc.file, line=exc.line, column=exc.column,
                             hint=f"{exc.hint}; {note}" if exc.hint else note)
        return exc
