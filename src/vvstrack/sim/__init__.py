"""The embedded demo: the paper's drawer experiment, simulated."""

from .scenario import SimulatedFrame, oblique_view, simulate

__all__ = ["SimulatedFrame", "oblique_view", "simulate"]
