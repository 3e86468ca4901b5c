"""The ROS 2 message definitions the package reads and writes, and plain-data conversion.

What both the CDR codec (:mod:`hydraulic_arc.bags.wire`) and the bag files
(:mod:`hydraulic_arc.bags.rosbag_mcap`) need, so that neither imports the other: the type
names (``pkg/msg/Type``), the ``ros2msg`` schema text exactly as rosbag2's MCAP plugin builds
it, the type hashes it stores, and :func:`to_plain` (rclpy messages to dicts and lists).

The ``.msg`` texts are read from an installed ROS (ament index or the pip wheels'
``share/``) when there is one, and otherwise from copies vendored beside this module, so it
needs neither rclpy nor a ROS install.
"""

from __future__ import annotations

import functools
import os
import pathlib
import re
import sys
from typing import Any, Dict, List, Optional

import yaml

from hydraulic_arc.core.errors import BagError

SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
_DELIMITER = '=' * 80 + '\n'

#: Where the vendored ``.msg`` files of ROS 2 Jazzy (common_interfaces 5.3, rcl_interfaces
#: 2.0) are, verbatim (package data, ``msg/<pkg>/msg/<Type>.msg``): rosbag2 stores the file
#: text as-is, so trailing spaces and comments matter.
VENDORED_MSG_DIR = pathlib.Path(__file__).resolve().parent / 'msg'


def _vendored_texts() -> Dict[str, str]:
    """Return ``{pkg/msg/Type: text}`` of the vendored files, bytes as stored (no newline
    translation)."""
    texts = {}
    for path in sorted(VENDORED_MSG_DIR.glob('*/msg/*.msg')):
        texts[f'{path.parent.parent.name}/msg/{path.stem}'] = path.read_bytes().decode('utf-8')
    return texts


_VENDORED_MSG: Dict[str, str] = _vendored_texts()
_VENDORED_TYPE_HASH: Dict[str, str] = {
    'sensor_msgs/msg/JointState':
        'RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e',
    'sensor_msgs/msg/FluidPressure':
        'RIHS01_22dfb2b145a0bd5a31a1ac3882a1b32148b51d9b2f3bab250290d66f3595bc32',
    'std_msgs/msg/Float64':
        'RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a',
    'std_msgs/msg/Header':
        'RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01',
    'builtin_interfaces/msg/Time':
        'RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197',
    'rosgraph_msgs/msg/Clock':
        'RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564',
    'diagnostic_msgs/msg/DiagnosticArray':
        'RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e',
    'diagnostic_msgs/msg/DiagnosticStatus':
        'RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4',
    'diagnostic_msgs/msg/KeyValue':
        'RIHS01_d68081eaa540288c5440753baecef0c4e16e81a5f78ad68902ded5100413bb42',
}

_TYPE_RE = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
# The same pattern rosbag2 uses to find a .msg file's dependencies (field types at line start).
_FIELD_TYPE_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'))


def normalize_type(msg_type: str) -> str:
    """
    Return the full ROS 2 type name ``pkg/msg/Type``.

    :param msg_type: ``pkg/msg/Type`` or ``pkg/Type``.
    :return: ``pkg/msg/Type``.
    :raises BagError: if the name is not a message type name.
    """
    match = _TYPE_RE.match(msg_type)
    if match is None:
        raise BagError(f'not a ROS 2 message type name: {msg_type!r}')
    return f'{match.group(1)}/{match.group(2) or "msg"}/{match.group(3)}'


def _prefixes() -> List[pathlib.Path]:
    """List the install prefixes to search for ``share/<pkg>/msg`` files, ament index first."""
    prefixes = [pathlib.Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                if p]
    # The pip wheels install share/ into the environment's prefix, without AMENT_PREFIX_PATH.
    prefixes.append(pathlib.Path(sys.prefix))
    return prefixes


@functools.lru_cache(maxsize=None)
def _installed_file(full_type: str, suffix: str) -> Optional[str]:
    """Return the text of an installed interface file, or None when there is none."""
    pkg, sub, name = full_type.split('/')
    for prefix in _prefixes():
        candidate = prefix / 'share' / pkg / sub / f'{name}{suffix}'
        try:
            return candidate.read_text(encoding='utf-8')
        except OSError:
            continue
    return None


def _msg_text(full_type: str, use_installed: bool) -> str:
    """Return one ``.msg`` file's text: installed copy if wanted and present, else vendored."""
    text = _installed_file(full_type, '.msg') if use_installed else None
    if text is None:
        text = _VENDORED_MSG.get(full_type)
    if text is None:
        raise BagError(f'no message definition for {full_type} (not installed, not vendored)')
    return text


@functools.lru_cache(maxsize=None)
def message_definition(msg_type: str, use_installed: bool = True) -> str:
    """
    Build the full ``ros2msg`` schema text of a type exactly as rosbag2's MCAP plugin does.

    The root ``.msg`` text comes first; then, depth first, each dependency not yet written,
    in sorted order of its name as the ``.msg`` file spells it (``std_msgs/Header``), as
    ``\\n`` + a line of 80 ``=`` + ``\\nMSG: std_msgs/Header\\n`` + that file's text.

    :param msg_type: ``pkg/msg/Type`` or ``pkg/Type``.
    :param use_installed: read the ``.msg`` files of an installed ROS where there are some;
        ``False`` uses only the vendored copies.
    :return: The schema text.
    :raises BagError: if a definition is found neither installed nor vendored.
    """
    seen = set()

    def append_recursive(full_type: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f'message definition of {msg_type} nests too deep')
        text = _msg_text(full_type, use_installed)
        pkg = full_type.split('/')[0]
        deps = set()
        for match in _FIELD_TYPE_RE.finditer(text):
            field_type = match.group(1)
            if field_type in _PRIMITIVES:
                continue
            deps.add(field_type if '/' in field_type else f'{pkg}/{field_type}')
        result = text
        for dep in sorted(deps):
            if dep not in seen:
                seen.add(dep)
                result += '\n' + _DELIMITER + 'MSG: ' + dep + '\n'
                result += append_recursive(normalize_type(dep), depth - 1)
        return result

    return append_recursive(normalize_type(msg_type), 50)


@functools.lru_cache(maxsize=None)
def type_hash(msg_type: str) -> str:
    """
    Return the type description hash (``RIHS01_...``) that rosbag2 stores as ``topic_type_hash``.

    :param msg_type: ``pkg/msg/Type`` or ``pkg/Type``.
    :return: The hash from the installed ``.json`` type description, else the vendored one,
        else ``''`` (what rosbag2 writes when it does not know the hash).
    """
    full_type = normalize_type(msg_type)
    text = _installed_file(full_type, '.json')
    if text is not None:
        try:
            for entry in yaml.safe_load(text).get('type_hashes', []):
                if entry.get('type_name') == full_type:
                    return str(entry['hash_string'])
        except (yaml.YAMLError, AttributeError, KeyError, TypeError):
            pass
    return _VENDORED_TYPE_HASH.get(full_type, '')


def to_plain(obj: Any) -> Any:
    """
    Convert an rclpy message (or nested arrays of numpy / array.array) to dicts and lists.

    :param obj: An rclpy message object, dict, sequence or scalar.
    :return: The same content as dicts, lists and Python scalars.
    """
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    fields = getattr(obj, 'get_fields_and_field_types', None)
    if callable(fields):
        return {name: to_plain(getattr(obj, name)) for name in fields()}
    if isinstance(obj, (bytes, bytearray)):
        # rclpy gives a `byte` field as a one-byte bytes object.
        return obj[0] if len(obj) == 1 else list(obj)
    if isinstance(obj, str):
        return obj
    if hasattr(obj, 'tolist'):  # numpy arrays and scalars, array.array
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj
