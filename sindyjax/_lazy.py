"""PEP 562 lazy exports, shared by :mod:`sindyjax`, :mod:`sindyjax.model` and
:mod:`sindyjax.quadcopter`: a name's submodule is imported on first access, then the name is
cached in the package's namespace (so ``__getattr__`` runs once per name)."""

import importlib

__all__ = ["load_lazy"]


def load_lazy(package: str, namespace: dict, table: dict[str, str], name: str):
    """``table[name]``'s submodule of ``package`` imported, ``name`` read from it and cached.

    Args:
        package: the package's ``__name__``.
        namespace: the package's ``globals()`` (the name is stored there).
        table: exported name -> submodule (relative, e.g. ``"_refine"``).
        name: the name asked for; must be a key of ``table``.
    """
    value = getattr(importlib.import_module(f".{table[name]}", package), name)
    namespace[name] = value
    return value
