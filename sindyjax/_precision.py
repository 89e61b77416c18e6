"""sindyjax's precision policy: identify in float64 without touching the rest of a program.

* ``import sindyjax`` changes no global JAX setting.
* :func:`sindyjax.fit` (and the ``sindyjax`` command line) build the regression rows and solve
  them in 64-bit, inside :func:`precision` ``("float64")``, whatever the process-wide setting:
  a notebook gets the command line's numbers. The model it returns holds its coefficients in
  the caller's precision (float32 unless the program enabled x64), so nothing 64-bit leaks
  into a 32-bit program.
* The functional core (:func:`sindyjax.stlsq`, sweeps, libraries, simulation) follows JAX's
  own convention and computes in the dtype of its inputs. Run a block in float64 with
  ``with sj.precision("float64"): ...`` or enable it for the whole process with
  ``jax.config.update("jax_enable_x64", True)`` (as the tests and the command line do).

The context is JAX's thread-local ``jax.enable_x64``: jit caches are keyed on it, so functions
compiled inside and outside the context do not mix.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import jax

__all__ = ["IDENTIFICATION_PRECISION", "precision"]

#: The precision :func:`sindyjax.fit` identifies in.
IDENTIFICATION_PRECISION = "float64"

_PRECISIONS = ("float64", "float32")


@contextlib.contextmanager
def precision(dtype: str = IDENTIFICATION_PRECISION) -> Iterator[None]:
    """Run a block in 64-bit (``"float64"``, default) or 32-bit (``"float32"``) JAX.

    Example:
        >>> with sj.precision("float64"):
        ...     xi = sj.stlsq(theta, dxdt, 0.1)  # float64 even if the program is float32

    Raises:
        ValueError: for a dtype other than ``"float64"`` or ``"float32"``.
    """
    name = getattr(dtype, "__name__", None) or str(dtype)
    if name not in _PRECISIONS:
        raise ValueError(f"precision must be 'float64' or 'float32'; got {dtype!r}.")
    with jax.enable_x64(name == "float64"):
        yield
