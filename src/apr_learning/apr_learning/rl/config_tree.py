"""Typed trees of frozen dataclasses: their leaves, typed values from YAML, dicts and dotted keys.

The trainer's configuration (``rl.config.TrainConfig``) is such a tree, with the env's own
``EnvConfig`` as one branch. Everything the command line, ``--config run.yaml`` and ``--set
key=value`` need is derived here from the dataclass fields and their annotations, so a field added
to any part of the tree is a flag, a ``--set`` key and a YAML key at once, with its type checked.

Supported leaf types: ``bool``, ``int``, ``float``, ``str``, ``X | None`` of those, and tuples
(``tuple[int, ...]`` or fixed ``tuple[float, float, float]``). A leaf may declare allowed values in
``field(metadata={"choices": (...)})``.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import inspect
import math
import textwrap
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from typing import Any


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range."""


@dataclass(frozen=True)
class Leaf:
    """One settable value of a tree: its dotted path, annotation, default and one-line help."""

    path: str
    type: Any
    default: Any
    doc: str
    choices: tuple[Any, ...] | None = None


def is_tree(obj_or_cls: Any) -> bool:
    return dataclasses.is_dataclass(obj_or_cls)


@cache
def field_types(cls: type) -> dict[str, Any]:
    """{field: resolved annotation} of a dataclass (string annotations resolved in its module)."""
    return typing.get_type_hints(cls)


@cache
def field_docs(cls: type) -> dict[str, str]:
    """{field: the attribute docstring under it, whitespace folded} of a dataclass."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # defined in a REPL or generated: no docs
        return {}
    body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
                docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def leaves(obj: Any, prefix: str = "") -> Iterator[Leaf]:
    """Every leaf of the tree ``obj`` (an instance: nested parts are read from it), depth first."""
    types_, docs = field_types(type(obj)), field_docs(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        path = f"{prefix}{key_of(obj, f)}"
        if is_tree(value):
            yield from leaves(value, path + ".")
        else:
            choices = f.metadata.get("choices")
            yield Leaf(path, types_[f.name], value, docs.get(f.name, ""), tuple(choices) if choices else None)


def key_of(obj: Any, f: dataclasses.Field) -> str:
    """The key of field ``f`` of ``obj``: its name, or, for a field with ``metadata["key_from"]``,
    the value of that other field (a branch whose type depends on it: the method's settings)."""
    return str(getattr(obj, f.metadata["key_from"])) if "key_from" in f.metadata else f.name


def shown(value: Any, limit: int = 120) -> str:
    """``repr(value)`` cut to ``limit`` characters (an int of 5000 digits has no repr at all)."""
    try:
        text = repr(value) if not isinstance(value, BaseException) else str(value)
    except ValueError:
        text = f"<{type(value).__name__} too large to show>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _whole(value: Any) -> int:
    if isinstance(value, bool) or not float(value).is_integer():
        raise TypeError(repr(value))
    return int(float(value)) if isinstance(value, float) else int(value)


def _finite(value: Any) -> float:
    # A string is read too: YAML 1.1 loads 1e-4 (no dot) as text.
    if isinstance(value, bool) or not math.isfinite(float(value)):
        raise TypeError(repr(value))
    return float(value)


def type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def coerce(tp: Any, value: Any) -> Any:
    """``value`` (as YAML or a caller gives it) as annotation ``tp``; TypeError / ValueError else."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return coerce(inner, value)
    if value is None:
        raise TypeError("None")
    if tp is bool:
        if not isinstance(value, bool):
            raise TypeError(type(value).__name__)
        return value
    if tp is int:
        return _whole(value)
    if tp is float:
        return _finite(value)
    if tp is str:
        if isinstance(value, dict | list | tuple | bytes | bool):
            raise TypeError(type(value).__name__)
        return str(value)
    if origin is tuple:
        items = list(value) if isinstance(value, list | tuple) else [value]
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(args[0], x) for x in items)
        if len(items) != len(args):
            raise ValueError(f"{len(args)} values wanted, got {len(items)}")
        return tuple(coerce(a, x) for a, x in zip(args, items, strict=True))
    raise TypeError(f"unsupported annotation {tp!r}")


class Text(str):
    """A value as typed on the command line: YAML for typed leaves (``[64, 64]``, ``true``, ``1e-4``),
    the text itself for string leaves (a song named ``yes`` stays a string; empty is None where
    None is allowed)."""


def _is_text_type(tp: Any) -> bool:
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return tp is str or (typing.get_origin(tp) in (typing.Union, types.UnionType) and args == [str])


def from_text(tp: Any, text: Text) -> Any:
    if _is_text_type(tp):
        return None if not text and tp is not str else str(text)
    import yaml  # noqa: PLC0415 - only command-line values need it

    try:
        return yaml.safe_load(text) if text.strip() else None
    except yaml.YAMLError as exc:
        raise ValueError(f"not YAML: {exc}") from exc


def coerce_leaf(leaf: Leaf, value: Any) -> Any:
    """``value`` as ``leaf``'s type and one of its choices; ConfigError naming the key else."""
    try:
        if isinstance(value, Text):
            value = from_text(leaf.type, value)
        out = coerce(leaf.type, value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConfigError(
            f"config key {leaf.path} wants {type_name(leaf.type)} (default {leaf.default!r}), "
            f"got {shown(value)} ({shown(exc)})"
        ) from exc
    if leaf.choices is not None and out not in leaf.choices:
        raise ConfigError(
            f"config key {leaf.path}: {shown(out)} unknown; use one of {', '.join(map(str, leaf.choices))}"
        )
    return out


def to_dict(obj: Any) -> dict[str, Any]:
    """The tree as plain nested dicts (tuples as lists), for YAML and JSON."""

    def plain(v: Any) -> Any:
        if is_tree(v):
            return {key_of(v, f): plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        return v

    return plain(obj)


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts → {dotted key: value} (an empty mapping, a branch with no fields, is dropped)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, Mapping):
            out |= flatten(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


def replace_paths(obj: Any, values: Mapping[str, Any]) -> Any:
    """A copy of the tree ``obj`` with each dotted leaf path of ``values`` set, typed by its leaf;
    an unknown path is a ConfigError listing the valid keys of its branch."""
    by_path = {leaf.path: leaf for leaf in leaves(obj)}
    for path in values:
        if path not in by_path:
            raise ConfigError(unknown_key_message(path, by_path))
    return _replace(obj, {p: coerce_leaf(by_path[p], v) for p, v in values.items()})


def _replace(obj: Any, typed: Mapping[str, Any]) -> Any:
    names = {key_of(obj, f): f.name for f in dataclasses.fields(obj)}
    direct: dict[str, Any] = {}
    groups: dict[str, dict[str, Any]] = {}
    for path, value in typed.items():
        head, dot, rest = path.partition(".")
        if dot:
            groups.setdefault(names[head], {})[rest] = value
        else:
            direct[names[head]] = value
    for name, sub in groups.items():
        direct[name] = _replace(getattr(obj, name), sub)
    try:
        return dataclasses.replace(obj, **direct)
    except (TypeError, ValueError) as exc:  # a part's own __post_init__ check
        raise ConfigError(f"bad config values {dict(typed)}: {exc}") from exc


def unknown_key_message(path: str, by_path: Mapping[str, Leaf]) -> str:
    """Names the unknown key, the valid keys of its branch (or the nearest spellings at the top)."""
    head = path.rsplit(".", 1)[0] + "." if "." in path else ""
    branch = sorted(p for p in by_path if head and p.startswith(head))
    near = branch or difflib.get_close_matches(path, list(by_path), n=6, cutoff=0.5)
    hint = f"valid keys: {', '.join(near)}" if near else "valid keys: python -m apr_learning.train --help"
    return f"unknown config key {path!r}; {hint}"


def from_dict(cls: type, data: Mapping[str, Any], prefix: str = "") -> Any:
    """A ``cls`` tree from nested dicts: missing keys keep their defaults, unknown keys raise."""
    if not isinstance(data, Mapping):
        raise ConfigError(
            f"{prefix.rstrip('.') or cls.__name__} must be a mapping, got {type(data).__name__}"
        )
    return replace_paths(cls(), flatten(data)) if data else cls()
