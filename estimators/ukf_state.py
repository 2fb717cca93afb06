"""The UKF's state ordering, named once (the filter in :mod:`estimators.ukf`, its options'
checks in :mod:`estimators.options`)."""

from __future__ import annotations

from enum import IntEnum


class E(IntEnum):
    """The estimator's state ordering (then the disturbances): the airframe's states but the
    attitude, which is a unit quaternion (body to NED, scalar first)."""

    VT = 0
    ALPHA = 1
    BETA = 2
    P = 3
    Q = 4
    R = 5
    H = 6
    PA = 7
    Q0 = 8
    Q1 = 9
    Q2 = 10
    Q3 = 11


N_E = len(E)
