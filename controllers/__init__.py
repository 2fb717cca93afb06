"""Controllers: one module per controller, each with one factory ``make(ctx)``, on the
interfaces, references and prediction model of :mod:`core`. They are named in
:mod:`harness.registry`."""
