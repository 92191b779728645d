"""Fixtures of the FEM tests: the sfepy peer solver (a helper module beside the tests, loaded by
path because the suite runs with --import-mode=importlib)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest


@pytest.fixture(scope="session")
def sfepy_peer() -> ModuleType:
    path = Path(__file__).with_name("sfepy_peer.py")
    spec = importlib.util.spec_from_file_location("fem_sfepy_peer", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
