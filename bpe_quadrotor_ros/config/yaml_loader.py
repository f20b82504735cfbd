"""Reading an experiment file: a bounded YAML loader, then :func:`~bpe_quadrotor_ros.config.parse.parse_config`.

:func:`load_config` reads an experiment YAML (see ``config/*.yaml``) into a frozen
:class:`~bpe_quadrotor_ros.config.schema.FormationConfig`; every problem is a
:class:`~bpe_quadrotor_ros.errors.ConfigError` of the form ``"<file>: <key path>: <reason>"``: an unreadable file,
malformed YAML (with its line), duplicate keys at any level (with both lines), then whatever
:func:`~bpe_quadrotor_ros.config.parse.parse_config` refuses.

Hostile input is refused cheaply, before any work that grows with it: files over :data:`MAX_FILE_BYTES`, text that
is not UTF-8, documents whose alias expansion exceeds :data:`MAX_NODES` nodes or :data:`MAX_EXPANDED_CHARS`
characters ("billion laughs"), nesting deeper than :data:`MAX_DEPTH`, scalars longer than
:data:`MAX_SCALAR_CHARS`, integers longer than :data:`MAX_INT_DIGITS` digits. No message formats an unbounded
value: reprs are cut to about 80 characters.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import yaml

from bpe_quadrotor_ros.config.fields import _MSG_CHARS, short
from bpe_quadrotor_ros.config.parse import parse_config
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.errors import ConfigError

# Bounds on a document, checked before any work that grows with it (an experiment file is a few kB).
MAX_FILE_BYTES = 256 * 1024  # [bytes] larger files are refused unread (libyaml parses this in ~0.3 s)
MAX_NODES = 100_000  # YAML nodes after alias expansion
MAX_EXPANDED_CHARS = 2_000_000  # scalar characters after alias expansion (bounds any repr of any value)
MAX_DEPTH = 64  # nesting of mappings and sequences
MAX_SCALAR_CHARS = 10_000  # one scalar (a description included)
MAX_INT_DIGITS = 30  # one integer literal (int() of thousands of digits is slow, then refused by Python)

_BaseLoader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when present: a 1 MB file in ~0.1 s
_INT_TAG = "tag:yaml.org,2002:int"
_MERGE_TAG = "tag:yaml.org,2002:merge"


class _Loader(_BaseLoader):
    """SafeLoader that refuses duplicate keys (the second one silently replaced the first) and reads ``1e7`` and
    ``1.0e7`` as floats (YAML 1.2; YAML 1.1 wants ``1.0e+7`` and made them strings: "expected a number, got str")."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        # A backstop of _check_tree's (tag, text) comparison: keys written differently but equal (1 and 0x1).
        counts: dict[Any, list[int]] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG:
                continue
            try:
                counts.setdefault(self.construct_object(key_node, deep=deep), []).append(key_node.start_mark.line)
            except TypeError:
                continue
        for key, lines in counts.items():
            if len(lines) > 1:
                raise yaml.constructor.ConstructorError(
                    None,
                    None,
                    f"duplicate key {short(key)} (line {lines[1] + 1}, first at line {lines[0] + 1})",
                    node.start_mark,
                )
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _check_tree(root: yaml.Node, source: str) -> None:
    """Refuse a composed document that is too big once its aliases are expanded, too deep, recursive, has an
    over-long scalar or integer, or a duplicate key; O(distinct nodes), so a billion-laughs bomb fails fast."""
    size: dict[int, tuple[int, int]] = {}  # id(node) -> (nodes, scalar chars) after expansion
    on_path: set[int] = set()

    def where(path: list[str]) -> str:
        return ".".join(path) if path else "(document)"

    def too_big(path: list[str]) -> ConfigError:
        return ConfigError(
            f"{source}: {where(path)}: the document is too large once its aliases are expanded (more than "
            f"{MAX_NODES} nodes or {MAX_EXPANDED_CHARS} characters); refused"
        )

    def walk(node: yaml.Node, path: list[str], depth: int) -> tuple[int, int]:
        nid = id(node)
        if nid in size:
            return size[nid]
        if nid in on_path:
            raise ConfigError(f"{source}: {where(path)}: recursive alias (a value contains itself)")
        if depth > MAX_DEPTH:
            raise ConfigError(f"{source}: {where(path)}: nested deeper than {MAX_DEPTH} levels")
        line = node.start_mark.line + 1
        if isinstance(node, yaml.ScalarNode):
            n_chars = len(node.value)
            if n_chars > MAX_SCALAR_CHARS:
                raise ConfigError(
                    f"{source}: {where(path)}: value at line {line} is {n_chars} characters long "
                    f"(at most {MAX_SCALAR_CHARS})"
                )
            if node.tag == _INT_TAG and n_chars > MAX_INT_DIGITS:
                raise ConfigError(
                    f"{source}: {where(path)}: integer at line {line} has {n_chars} digits (at most {MAX_INT_DIGITS})"
                )
            size[nid] = (1, n_chars + 1)
            return size[nid]
        on_path.add(nid)
        nodes, chars = 1, 0
        if isinstance(node, yaml.SequenceNode):
            children = [(item, f"[{k}]") for k, item in enumerate(node.value)]
        else:
            children = []
            first_line: dict[tuple[str, str], str] = {}
            for key_node, value_node in node.value:
                if isinstance(key_node, yaml.ScalarNode) and key_node.tag != _MERGE_TAG:
                    k = (key_node.tag, key_node.value)
                    mark = key_node.start_mark
                    at = f"line {mark.line + 1}, column {mark.column + 1}"
                    if k in first_line:
                        name = key_node.value[:_MSG_CHARS]
                        raise ConfigError(
                            f"{source}: {where(path + [name])}: duplicate key at {at} (first at {first_line[k]}); "
                            "the second would silently replace the first"
                        )
                    first_line[k] = at
                label = key_node.value[:_MSG_CHARS] if isinstance(key_node, yaml.ScalarNode) else "<key>"
                children.append((key_node, label))
                children.append((value_node, label))
        for child, label in children:
            if label.startswith("[") and path:
                child_path = path[:-1] + [path[-1] + label]
            else:
                child_path = path + [label]
            c_nodes, c_chars = walk(child, child_path, depth + 1)
            nodes, chars = nodes + c_nodes, chars + c_chars
            if nodes > MAX_NODES or chars > MAX_EXPANDED_CHARS:
                raise too_big(path)
        on_path.discard(nid)
        size[nid] = (nodes, chars)
        return size[nid]

    walk(root, [], 0)


def _read_yaml(text: str, source: str) -> Any:
    """Parse one YAML document under the bounds above; ConfigError on anything wrong with it."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_tree(node, source)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = " ".join((getattr(exc, "problem", None) or str(exc)).split())  # one line
        raise ConfigError(f"{source}: malformed YAML: {at}{problem[:200]}") from None
    except ConfigError:
        raise
    except (ValueError, OverflowError) as exc:  # a constructor's int()/datetime() on a bad scalar
        raise ConfigError(f"{source}: malformed YAML: bad value ({' '.join(str(exc)[:200].split())})") from None
    except RecursionError:
        raise ConfigError(f"{source}: malformed YAML: nested too deeply") from None
    finally:
        loader.dispose()


def load_config(path: str | os.PathLike[str]) -> FormationConfig:
    """Read and validate an experiment YAML.

    Args:
        path: the file (a shipped name such as ``"paper_flight"`` goes through
            :func:`~bpe_quadrotor_ros.config.paths.resolve_config` first).

    Raises:
        ConfigError: ``"<file>: <key path>: <reason>"`` (unreadable, too large or not UTF-8 file, malformed YAML
            with its line, duplicate keys, an alias bomb, ...).
    """
    p = Path(path)
    source = str(p)
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)  # never more: a huge file is refused unread
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read the file ({exc.strerror or exc})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(f"{source}: the file is larger than {MAX_FILE_BYTES} bytes; not an experiment config")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{source}: not a UTF-8 text file (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
        ) from None
    data = _read_yaml(text, source)
    if data is None:
        raise ConfigError(f"{source}: the file is empty")
    return parse_config(data, source)
