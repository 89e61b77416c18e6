"""``jax.jit`` and ``equinox.filter_jit`` with one hook: a store for compiled programs.

The package declares the programs it runs with :func:`filter_jit` and :func:`jit` from here.
They are exactly :func:`equinox.filter_jit` and :func:`jax.jit` until a store is installed
with :func:`install`; nothing in the package installs one, and a library user's process never
has one. The ``sindyjax`` command installs its on-disk store (``sindyjax/cli/_programs.py``:
compiled executables kept across processes, so a warm run neither traces nor lowers). This
module knows nothing of what a store does: a store is any object with a method
``program(declared) -> callable``, called once per declared program and store, whose result
then takes that program's calls.
"""

from __future__ import annotations

import functools
from typing import Any, Protocol

import equinox as eqx
import jax

__all__ = ["Declared", "filter_jit", "install", "installed", "jit"]


class Store(Protocol):
    """What :func:`install` takes: the programs of declared functions."""

    def program(self, declared: Declared) -> Any:
        """A callable that takes ``declared``'s calls (its arguments, its result)."""
        ...


_STORE: list[Store | None] = [None]


def install(store: Store | None) -> None:
    """Give every declared program's calls to ``store`` (``None``: plain jit again)."""
    _STORE[0] = store


def installed() -> Store | None:
    """The installed store, or ``None``."""
    return _STORE[0]


class Declared:
    """A jitted function declared for a store: ``fun`` with its plain ``jitted`` form.

    Attributes:
        fun: the Python function.
        jitted: ``equinox.filter_jit(fun)`` or ``jax.jit(fun, static_argnames=static)``.
        filter: whether it is the former (arrays traced, everything else static).
        static: the static argument names of the latter.
        key: what ``fun`` closes over, described by its factory (``None`` for a module-level
            function).
    """

    def __init__(self, fun, jitted, *, filter: bool, static: tuple[str, ...], key):
        functools.update_wrapper(self, fun)
        if key is None and getattr(fun, "__closure__", None):
            raise ValueError(
                f"{fun.__qualname__} closes over values: give key= (a description of them) to "
                "declare it."
            )
        self.fun, self.jitted, self.filter, self.static, self.key = fun, jitted, filter, static, key
        self._bound: tuple[Store, Any] | None = None

    def __call__(self, *args, **kwargs):
        store = _STORE[0]
        if store is None:
            return self.jitted(*args, **kwargs)
        bound = self._bound
        if bound is None or bound[0] is not store:
            bound = self._bound = (store, store.program(self))
        return bound[1](*args, **kwargs)


def filter_jit(fun=None, *, key=None):
    """:func:`equinox.filter_jit` (arrays traced, everything else static), declared for a
    store. ``key``: a description of what ``fun`` closes over (required for a closure)."""
    if fun is None:
        return functools.partial(filter_jit, key=key)
    return Declared(fun, eqx.filter_jit(fun), filter=True, static=(), key=key)


def jit(fun=None, *, static_argnames=(), key=None):
    """:func:`jax.jit` (every argument traced but ``static_argnames``), declared for a store.
    ``key`` as for :func:`filter_jit`."""
    if fun is None:
        return functools.partial(jit, static_argnames=static_argnames, key=key)
    names = (static_argnames,) if isinstance(static_argnames, str) else tuple(static_argnames)
    return Declared(fun, jax.jit(fun, static_argnames=names), filter=False, static=names, key=key)
