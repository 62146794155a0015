"""Training methods: what each adds to residual PPO (``base.Method``), and their registry."""

from apr_learning.methods.base import Method, MethodContext, NoSettings
from apr_learning.methods.registry import (
    import_methods,
    method_class,
    method_label,
    method_names,
    method_with_role,
    register_method,
    unregister_method,
)

__all__ = [
    "Method",
    "MethodContext",
    "NoSettings",
    "import_methods",
    "method_class",
    "method_label",
    "method_names",
    "method_with_role",
    "register_method",
    "unregister_method",
]
