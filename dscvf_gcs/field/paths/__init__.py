"""Path catalogue (plug-in point: one module per family, each giving f, f′, f″ vectorised over w)."""
from .base import Path
from .circle import Circle

__all__ = ["Path", "Circle"]
