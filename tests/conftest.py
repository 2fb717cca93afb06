"""Test-wide setup: one BLAS thread (see harness/__init__.py), set before numpy is imported;
the ``stub`` fixture (a scripted controller, tests/stub_controllers.py)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest

from harness import registry
from tests import stub_controllers


@pytest.fixture
def stub(monkeypatch):
    """Register a scripted controller under the name 'stub-<action>'."""

    def register(action: str, at_s: float) -> str:
        name = f"stub-{action}"
        entry = registry.Entry("controller", name, "test", f"tests.stub_controllers:{name}",
                               tracks={registry.ANY: ()})
        monkeypatch.setitem(registry.ENTRIES, ("controller", name), entry)
        monkeypatch.setattr(stub_controllers, name, stub_controllers.make(action, at_s),
                            raising=False)
        return name

    return register
