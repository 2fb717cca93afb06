"""What controllers and estimators share: the interfaces and the design context
(:mod:`core.interfaces`), the references (:mod:`core.reference`), the disturbance channels
(:mod:`core.channels`), the nonlinear prediction model (:mod:`core.prediction`) and its
compiled functions (:mod:`core.codegen`)."""
