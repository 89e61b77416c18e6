"""``sindyjax.discover``: the generic engine with a library, the quadcopter's without one."""

from __future__ import annotations

from .identification import Library

__all__ = ["discover"]


def discover(data, library=None, effects=None, **options):
    """Find where a model and data disagree and name the missing effect.

    Two forms, told apart by the second argument:

    * ``sj.discover(data, library, effects, *, mask=None, validate=None, ...)``: any system,
      through the generic engine (:func:`sindyjax.discrepancy.discover`): the nominal model is
      the ``library`` (within ``mask``), the candidates are :class:`~sindyjax.Effect` objects
      with pointwise ``terms(x, u)``.
    * ``sj.discover(flight, validate=None, *, effects=None, ...)``: a 12-state quadcopter
      flight against the paper's model and the quadcopter's catalogue
      (:func:`sindyjax.quadcopter.discovery.discover`).

    Args:
        data: the data (any form :func:`sindyjax.fit` accepts), or a quadcopter flight.
        library: a :class:`~sindyjax.Library` for the generic form; for the quadcopter form
            the held-out flight (``validate``) or ``None``.
        effects: the candidate effects (generic form), or the catalogue to select from.
        **options: passed to the chosen form.

    Returns:
        A :class:`sindyjax.discrepancy.Discovery` or a
        :class:`sindyjax.quadcopter.discovery.DiscoveryReport`.
    """
    if isinstance(library, Library):
        from .discrepancy import discover as generic

        if effects is None:
            raise ValueError("the generic discover(data, library, effects) needs effects.")
        return generic(data, library, effects, **options)
    from .quadcopter.discovery import discover as quadcopter

    if library is not None:
        if "validate" in options:
            raise ValueError("validate given twice (positionally and as validate=).")
        options["validate"] = library
    return quadcopter(data, effects=effects, **options)
