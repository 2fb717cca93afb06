"""Moved to :mod:`aircraft.plant`; kept only for ``surrogates/fidelity.py``, which imports it
until fidelity moves to ``harness/studies`` (the surrogate branch). Delete it then."""

from aircraft.plant import SurfaceLimits, Wind

__all__ = ["SurfaceLimits", "Wind"]
