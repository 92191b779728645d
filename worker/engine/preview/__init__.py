"""Instant preview: a reduced model of a designed skin's outer surface as a function of the actuation,
fitted to FEM solves over the head's actuator ranges (build.py), stored in one small file and
evaluated in microseconds (model.py), here or in a browser."""

from .build import build_preview
from .model import PreviewModel, evaluate_preview, load_preview

__all__ = ["build_preview", "PreviewModel", "evaluate_preview", "load_preview"]
