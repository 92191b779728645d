"""The small bundle and one preview built on it, shared by the engine and CLI tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.service import small_bundle
from worker.engine.preview import build_preview

SAMPLES, HELD_OUT = 8, 6


@pytest.fixture(scope="session")
def bundle(tmp_path_factory) -> Path:
    return small_bundle.build_small_bundle(tmp_path_factory.mktemp("preview") / "bundle")


@pytest.fixture(scope="session")
def built(bundle, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("preview") / "out"
    return out, build_preview(bundle, out, samples=SAMPLES, held_out=HELD_OUT, seed=3)
