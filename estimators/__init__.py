"""Estimators: one module per estimator, each with one factory ``make(ctx)``, on the
interfaces and the prediction model of :mod:`core`; independent of the controllers they feed.
They are named in :mod:`harness.registry`."""
