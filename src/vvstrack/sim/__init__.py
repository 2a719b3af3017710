"""Simulated worlds for the demo and the tests: the drawer scenario, exact ring renders, MuJoCo's scene."""

from .scenario import SimulatedFrame, oblique_view, simulate
from .synthetic import measure_rings, model_rings, render_rings, ring_detections

__all__ = [
    "SimulatedFrame",
    "measure_rings",
    "model_rings",
    "oblique_view",
    "render_rings",
    "ring_detections",
    "simulate",
]
