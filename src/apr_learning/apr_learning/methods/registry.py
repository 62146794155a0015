"""The methods the trainer knows, by name: the built-ins, installed plugins, and your own.

    from apr_learning.methods import Method, register_method

    @register_method
    class MyPenalty(Method):
        name = "my_penalty"
        ...

Then ``python -m apr_learning.train --import my_penalty.py --method my_penalty ...`` (or an
installed package's entry point in the group ``apr_learning.methods``). The tables, separation
reports and grids read their method lists and labels from here.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import importlib.util
import sys
from pathlib import Path

from apr_learning.methods.apr import AdversarialPostureRegularization
from apr_learning.methods.base import Method
from apr_learning.methods.pianomime import FingertipTracking
from apr_learning.methods.task import TaskOnly
from apr_learning.rl.config_tree import ConfigError

ENTRY_POINT_GROUP = "apr_learning.methods"
"""Installed packages register methods by an entry point here (``name = "pkg.module:Class"``)."""

_REGISTRY: dict[str, type[Method]] = {}
_ROLES = (None, "ours", "baseline")


def register_method(cls: type[Method]) -> type[Method]:
    """Add ``cls`` under ``cls.name`` (a class decorator). Registering another class under a taken
    name is an error; the same class again (a module imported twice) is a no-op."""
    name = getattr(cls, "name", None)
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise TypeError(f"{cls!r} is not a subclass of apr_learning.methods.Method")
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"{cls.__name__}.name must be an identifier (it is a --set prefix), got {name!r}")
    if not dataclasses.is_dataclass(cls.Settings):
        raise TypeError(f"{cls.__name__}.Settings must be a dataclass, got {cls.Settings!r}")
    if cls.role not in _ROLES:
        raise ValueError(f"{cls.__name__}.role must be one of {_ROLES}, got {cls.role!r}")
    if not getattr(cls, "label", None):
        cls.label = name
    taken = _REGISTRY.get(name)
    if taken is not None and (taken.__module__, taken.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ValueError(f"method name {name!r} is taken by {taken.__module__}.{taken.__qualname__}")
    _REGISTRY[name] = cls
    return cls


def unregister_method(name: str) -> None:
    """Remove a registered method (tests that register their own)."""
    _REGISTRY.pop(name, None)


def method_names() -> tuple[str, ...]:
    """Registered method names in registration order (built-ins: task, pianomime, apr)."""
    return tuple(_REGISTRY)


def method_class(name: str) -> type[Method]:
    """The method registered as ``name`` (installed entry points are tried when it is not)."""
    if name not in _REGISTRY:
        _load_entry_point(name)
    if name not in _REGISTRY:
        raise ConfigError(
            f"method {name!r} unknown: use one of {', '.join(_REGISTRY)}, or register your own "
            "(--import my_method.py; docs/training.md, 'Add your own method')"
        )
    return _REGISTRY[name]


def method_label(name: str) -> str:
    """Its label for tables and plots (the name itself for a method not registered here)."""
    cls = _REGISTRY.get(name)
    return cls.label if cls is not None else name


def method_with_role(role: str) -> str | None:
    """The first registered method with ``role`` (``ours`` / ``baseline``), or None."""
    return next((n for n, c in _REGISTRY.items() if c.role == role), None)


def _load_entry_point(name: str) -> None:
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            register_method(ep.load())


def import_methods(spec: str) -> None:
    """Import a module whose import registers methods: a dotted module name, or a ``.py`` path."""
    path = Path(spec)
    try:
        if spec.endswith(".py"):
            if not path.is_file():
                raise ConfigError(f"--import {spec}: no such file")
            module_name = f"apr_user_methods.{path.stem}"
            if module_name in sys.modules:
                return
            loader_spec = importlib.util.spec_from_file_location(module_name, path)
            module = importlib.util.module_from_spec(loader_spec)  # type: ignore[arg-type]
            sys.modules[module_name] = module
            try:
                loader_spec.loader.exec_module(module)  # type: ignore[union-attr]
            except BaseException:
                del sys.modules[module_name]  # a failed import leaves nothing half-registered behind
                raise
        else:
            importlib.import_module(spec)
    except ConfigError:
        raise
    except (ImportError, SyntaxError) as exc:
        raise ConfigError(f"--import {spec}: {type(exc).__name__}: {exc}") from exc


for _builtin in (TaskOnly, FingertipTracking, AdversarialPostureRegularization):
    register_method(_builtin)
