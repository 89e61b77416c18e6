"""PEP 562 module attributes, the one mechanism of :mod:`sindyjax`, :mod:`sindyjax.model`,
:mod:`sindyjax.discrepancy` and :mod:`sindyjax.quadcopter`.

A package lists, beside what it imports eagerly, the names it exports lazily (name ->
submodule: the submodule is imported on first access, then the name is cached in the
package's namespace, so ``__getattr__`` runs once per name), the subpackages it opens on
first access, and the names that moved elsewhere (read from their new home with a
``DeprecationWarning`` that says where to import them from).
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Iterable, Mapping

__all__ = ["Moved", "module_attributes"]


class Moved:
    """Names of a package that now live in ``target`` (a module path), for ``why``."""

    def __init__(self, names: Iterable[str], target: str, why: str):
        self.names, self.target, self.why = frozenset(names), target, why


def module_attributes(
    package: str,
    namespace: dict,
    *,
    lazy: Mapping[str, str] = {},  # noqa: B006 - read only
    subpackages: Iterable[str] = (),
    moved: Iterable[Moved] = (),
) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """The package's ``__getattr__`` and ``__dir__``.

    Args:
        package: the package's ``__name__``.
        namespace: the package's ``globals()`` (what is loaded is stored there).
        lazy: exported name -> submodule (relative, e.g. ``"_refine"``).
        subpackages: submodules imported on first access as attributes.
        moved: names that moved, each group with its new home.

    Returns:
        ``(__getattr__, __dir__)`` to assign at the package's top level.
    """
    subpackages, moved = frozenset(subpackages), tuple(moved)

    def __getattr__(name: str):
        if name in lazy:
            value = getattr(importlib.import_module(f".{lazy[name]}", package), name)
        elif name in subpackages:
            value = importlib.import_module(f".{name}", package)
        else:
            for group in moved:
                if name in group.names:
                    warnings.warn(
                        f"{package}.{name} moved to {group.target}.{name} ({group.why}); import "
                        "it from there. The old path will be removed.",
                        DeprecationWarning,
                        stacklevel=2,
                    )
                    return getattr(importlib.import_module(group.target), name)
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        extra = set(lazy) | subpackages
        for group in moved:
            extra |= group.names
        return sorted(set(namespace) | extra)

    return __getattr__, __dir__
