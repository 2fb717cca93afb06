"""Controllers and estimators: the interfaces and the context they are designed from
(:mod:`controllers.base`), the references they track (:mod:`controllers.reference`), and one
module per controller or estimator, each with one factory ``make(ctx)``. They are named in
:mod:`harness.registry`."""
