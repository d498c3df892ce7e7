"""Message definition text for MCAP schemas, built the way rosbag2 (ROS 2 Jazzy) builds it.

No ROS client library import: definitions are read from the installed interface files
``<prefix>/share/<pkg>/msg/<Type>.msg`` (or ``.idl``), type hashes from the generated
``<Type>.json``.

Format (``ros2msg``, rosbag2 docs/message_definition_encoding.md and
rosbag2_cpp/src/rosbag2_cpp/message_definitions/local_message_definition_source.cpp, branch
jazzy, read for reference):

* the root type's ``.msg`` file text, verbatim (comments included);
* then, depth first, for every dependency not emitted yet: ``"\\n"``, a line of exactly
  80 ``=``, a line ``MSG: <name>`` and that type's file text, followed by its own dependencies.
  ``<name>`` is the dependency exactly as written in the field declaration, with the package
  added when it was omitted (``Pose pose`` inside geometry_msgs gives ``geometry_msgs/Pose``) —
  so it is usually ``pkg/Type`` without ``/msg/``.
* The dependencies of one definition are visited in byte-wise sorted order (rosbag2 keeps them
  in a ``std::set<std::string>``); a type appears only once in the whole text.
* Field types are found with rosbag2's regular expression (a type token at the start of a
  line, optionally followed by ``[...]``, then whitespace); the listed primitive names are
  skipped. Types rosbag2 does not list (e.g. ``wstring``) are therefore looked up as messages,
  fail, and — exactly as in rosbag2 — make the whole definition fall back to IDL.
* If any ``.msg`` file is missing the whole definition is rebuilt from ``.idl`` files
  (``ros2idl``): every section, the root included, is preceded by the 80 ``=`` line and
  ``IDL: pkg/msg/Type``; dependencies come from ``#include "pkg/msg/Type.idl"`` lines.
* A type name that does not look like ``pkg/Type`` or ``pkg/msg/Type`` gives encoding
  ``unknown`` with empty text; a type whose files cannot be found at all raises
  :class:`DefinitionNotFoundError` (rosbag2's writer then stores an empty definition with an
  empty encoding, see :func:`definition_or_empty`).

Services (``/srv/`` roots) are not supported: the recorder records topics only.
"""
from __future__ import annotations

import importlib.util
import json
import os
import re
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable, Optional, Sequence

from quad_record.errors import BagError

__all__ = [
    'DELIMITER_LINE',
    'DefinitionNotFoundError',
    'MessageDefinition',
    'definition_or_empty',
    'find_share_dir',
    'full_definition',
    'msg_dependencies',
    'type_hash',
]

#: The 80 '=' characters that start every dependent section.
DELIMITER_LINE = '=' * 80
_MAX_DEPTH = 50  # rosbag2's ROSBAG2_CPP_LOCAL_MESSAGE_DEFINITION_SOURCE_MAX_RECURSION_DEPTH

# The three expressions below reproduce rosbag2's (ECMAScript std::regex semantics coincide
# with Python's re for these patterns: '^' without MULTILINE anchors at the text start only).
_PACKAGE_TYPENAME = re.compile(r'^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$')
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8',
    'int16', 'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'})


class DefinitionNotFoundError(BagError, LookupError):
    """No interface file (or no package share directory) for a message type."""


@dataclass(frozen=True)
class MessageDefinition:
    """A complete (self-contained) message definition as stored in an MCAP schema.

    type_name: e.g. 'nav_msgs/msg/Odometry'; encoding: 'ros2msg', 'ros2idl', 'unknown' or ''
    (not found); text: the concatenated definition (UTF-8 when stored).
    """

    type_name: str
    encoding: str
    text: str


ShareLocator = Callable[[str], Path]


def _candidate_prefixes(package: str) -> list[Path]:
    prefixes: list[Path] = []
    # 1. The Python package of the interface: <prefix>/lib/pythonX.Y/site-packages/<pkg>.
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            parts = Path(loc).resolve().parents
            # site-packages -> pythonX.Y -> lib -> prefix
            if len(parts) >= 4:
                prefixes.append(parts[3])
    # 2. This interpreter's prefix (a venv holding the ROS wheels).
    prefixes.append(Path(sys.prefix))
    # 3. Colcon/ament style prefix lists.
    for var in ('AMENT_PREFIX_PATH', 'CMAKE_PREFIX_PATH'):
        prefixes.extend(Path(p) for p in os.environ.get(var, '').split(os.pathsep) if p)
    return prefixes


@lru_cache(maxsize=None)
def find_share_dir(package: str) -> Path:
    """Share directory of an installed ROS package (``<prefix>/share/<package>``).

    Tries ament_index_python (needs AMENT_PREFIX_PATH), then the prefix the package's Python
    module is installed in, then ``sys.prefix``, then AMENT_PREFIX_PATH/CMAKE_PREFIX_PATH
    entries. Raises DefinitionNotFoundError if none has the package.
    """
    if not re.fullmatch(r'[A-Za-z0-9_]+', package):
        raise DefinitionNotFoundError(f'not a ROS package name: {package!r}')
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(package))
    except Exception:  # noqa: BLE001 - missing index/env var/package: use the fallbacks
        pass
    for prefix in _candidate_prefixes(package):
        share = prefix / 'share' / package
        if share.is_dir():
            return share
    raise DefinitionNotFoundError(
        f'package {package!r} not found (no ament index entry, no {package}/ share '
        f'directory next to its Python module or under {sys.prefix}/share)')


def msg_dependencies(text: str, package_context: str) -> list[str]:
    """Non-primitive field types of a .msg/.srv text, sorted and unique (rosbag2 rules).

    A type without a package gets ``package_context/`` prepended. Example: ``Pose pose`` in
    geometry_msgs gives ``geometry_msgs/Pose``.
    """
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVE_TYPES:
            continue
        deps.add(name if '/' in name else f'{package_context}/{name}')
    return sorted(deps)  # str order == std::string byte order for ASCII names


def _idl_dependencies(text: str) -> list[str]:
    return sorted({m.group(1) for m in _IDL_INCLUDE.finditer(text)})


class _Source:
    """One definition lookup (one cache of loaded files), like rosbag2's source object."""

    def __init__(self, locate: ShareLocator):
        self._locate = locate
        self._specs: dict[tuple[str, str], tuple[str, list[str]]] = {}

    def load(self, name: str, fmt: str) -> tuple[str, list[str]]:
        key = (name, fmt)
        if key in self._specs:
            return self._specs[key]
        match = _PACKAGE_TYPENAME.fullmatch(name)
        if match is None:
            raise _NameNotUnderstood(name)
        package, base = match.group(1), match.group(2)
        try:
            share = self._locate(package)
        except DefinitionNotFoundError as exc:
            raise DefinitionNotFoundError(name) from exc
        path = share / 'msg' / f'{base}.{fmt}'
        try:
            # rosbag2 reads the file bytes unchanged; newline='' keeps CRLF files verbatim.
            with open(path, encoding='utf-8', newline='') as handle:
                text = handle.read()
        except OSError as exc:
            raise DefinitionNotFoundError(name) from exc
        deps = msg_dependencies(text, package) if fmt == 'msg' else _idl_dependencies(text)
        self._specs[key] = (text, deps)
        return self._specs[key]

    def append_recursive(self, name: str, fmt: str, seen: set, depth: int) -> str:
        if depth <= 0:
            raise DefinitionNotFoundError(f'maximum recursion depth reached resolving {name}')
        text, deps = self.load(name, fmt)
        parts = [text]
        for dep in deps:
            if (dep, fmt) not in seen:
                seen.add((dep, fmt))
                parts.append('\n')
                parts.append(_delimiter(dep, fmt))
                parts.append(self.append_recursive(dep, fmt, seen, depth - 1))
        return ''.join(parts)


class _NameNotUnderstood(Exception):
    pass


def _delimiter(name: str, fmt: str) -> str:
    return f'{DELIMITER_LINE}\n{"MSG" if fmt == "msg" else "IDL"}: {name}\n'


def full_definition(type_name: str, locate: Optional[ShareLocator] = None) -> MessageDefinition:
    """Complete definition text of a message type, as rosbag2 Jazzy stores it in MCAP schemas.

    type_name: 'pkg/msg/Type' (or 'pkg/Type'). locate: package name -> share directory
    (default :func:`find_share_dir`; tests pass their own). Raises DefinitionNotFoundError when
    neither the .msg nor the .idl files of the type and all its dependencies exist.
    """
    if not isinstance(type_name, str) or not type_name:
        raise ValueError(f'type_name must be a non-empty str like "pkg/msg/Type", got {type_name!r}')
    if '/srv/' in type_name:
        raise DefinitionNotFoundError(f'service definitions are not supported: {type_name}')
    source = _Source(locate or find_share_dir)
    try:
        try:
            text = source.append_recursive(type_name, 'msg', set(), _MAX_DEPTH)
            return MessageDefinition(type_name, 'ros2msg', text)
        except DefinitionNotFoundError:
            # Same fallback as rosbag2: rebuild everything from .idl files.
            text = _delimiter(type_name, 'idl') + source.append_recursive(
                type_name, 'idl', set(), _MAX_DEPTH)
            return MessageDefinition(type_name, 'ros2idl', text)
    except _NameNotUnderstood:
        return MessageDefinition(type_name, 'unknown', '')


def definition_or_empty(type_name: str,
                        locate: Optional[ShareLocator] = None) -> MessageDefinition:
    """:func:`full_definition`, or rosbag2's empty definition (encoding '') if not found."""
    try:
        return full_definition(type_name, locate)
    except DefinitionNotFoundError:
        return MessageDefinition(type_name, '', '')


def type_hash(type_name: str, locate: Optional[ShareLocator] = None) -> str:
    """REP-2011 type hash ('RIHS01_<64 hex>') from share/<pkg>/msg/<Type>.json, '' if unknown."""
    match = _PACKAGE_TYPENAME.fullmatch(type_name)
    if match is None:
        return ''
    package, base = match.group(1), match.group(2)
    try:
        path = (locate or find_share_dir)(package) / 'msg' / f'{base}.json'
        data = json.loads(path.read_text(encoding='utf-8'))
    except (DefinitionNotFoundError, OSError, ValueError):
        return ''
    full_name = f'{package}/msg/{base}'
    for entry in data.get('type_hashes', ()):
        if entry.get('type_name') == full_name:
            return str(entry.get('hash_string', ''))
    return ''


def known_primitive_types() -> Sequence[str]:
    """The primitive names rosbag2 skips when looking for nested types (sorted)."""
    return sorted(_PRIMITIVE_TYPES)
