"""The controllers and estimators a run can name, each built by a factory from a context.

Factories are imported lazily ("module:function"), so naming one controller never imports
the solvers of another.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from controllers.base import Controller, ControllerContext, Estimator

#: name -> (one-line description, "module:factory"); factory(ctx) -> Controller.
CONTROLLERS: dict[str, tuple[str, str]] = {
    "hold": ("holds the trim command (a do-nothing controller, for benchmarks)",
             "controllers.hold:make"),
    "lqr": ("LQR with integral action on the plant linearised about trim, gain-scheduled",
            "controllers.lqr:make"),
    "lmpc": ("linear MPC with integral action (dissertation 1.5.1, 3.3), OSQP",
             "controllers.lmpc:make"),
    "lmpc-fd": ("linear MPC with time-varying fault detection and reconfiguration (ch. 3)",
                "controllers.lmpc:make_with_fd"),
    "blocking": ("move-blocking linear MPC (ch. 4): strategy none|fixed|moving|lqr",
                 "controllers.blocking:make"),
}

#: name -> (description, "module:factory"); factory(ctx) -> Estimator.
ESTIMATORS: dict[str, tuple[str, str]] = {
    "passthrough": ("the measurement is the estimate (needs every state measured)",
                    "controllers.estimators:make"),
}

#: The estimator a sensor preset gets unless the run names one.
DEFAULT_ESTIMATOR = {"full": "passthrough", "truth": "passthrough", "alpha-psi": "ukf"}


def load_factory(table: dict[str, tuple[str, str]], kind: str, name: str) -> Callable:
    if name not in table:
        raise ValueError(f"unknown {kind} {name!r}; allowed: {', '.join(table)}")
    module, func = table[name][1].split(":")
    try:
        return getattr(importlib.import_module(module), func)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"{kind} {name!r} is not available in this build: {e}") from None


def make_controller(name: str, ctx: ControllerContext) -> Controller:
    return load_factory(CONTROLLERS, "controller", name)(ctx)


def make_estimator(name: str, ctx: ControllerContext) -> Estimator:
    return load_factory(ESTIMATORS, "estimator", name)(ctx)
