"""The files shipped with the package: the paper's printer and camera, the robot demo scene's arm.

The printer model is from mc_rtc_ros_data (BSD-2, its LICENSE is kept beside it); the camera file has
the Asus Xtion intrinsics of the paper (640 x 480, fx = fy = 570.3422). The arm (boxes, four joints)
was written for this package.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..camera import Camera
    from ..model import ArticulatedModel

__all__ = ["arm_markers_path", "load_arm", "load_printer", "printer_markers_path", "xtion_camera_path"]


def _folder() -> Path:
    return Path(str(resources.files(__name__)))


def printer_markers_path() -> Path:
    """The markers file of the paper's printer: six rings, the drawer joint, the virtual distance joint."""
    return _folder() / "objects" / "printer.markers.yaml"


def arm_markers_path() -> Path:
    """The markers file of the robot demo scene's arm: four joints, 19 identical rings (boxes, ours)."""
    return _folder() / "objects" / "arm" / "arm.markers.yaml"


def xtion_camera_path() -> Path:
    """The ROS camera_calibration file of the paper's Asus Xtion camera."""
    return _folder() / "xtion.yaml"


def load_printer(*, exact: bool = False) -> tuple[ArticulatedModel, Camera]:
    """The paper's printer and its camera, read from the shipped files.

    With ``exact``, both are declared exact (no intrinsics or ring-placement uncertainty): what a simulation
    that renders with these very files sees. The files themselves leave it to the documented defaults.
    """
    from ..model import ArticulatedModel

    return _declared(ArticulatedModel.from_markers_file(printer_markers_path()), exact)


def load_arm(*, exact: bool = False) -> tuple[ArticulatedModel, Camera]:
    """The robot demo scene's arm and the paper's camera, read from the shipped files (``exact``: as above)."""
    from ..model import ArticulatedModel

    return _declared(ArticulatedModel.from_markers_file(arm_markers_path()), exact)


def _declared(model: ArticulatedModel, exact: bool) -> tuple[ArticulatedModel, Camera]:
    from ..camera import Camera

    camera = Camera.from_file(xtion_camera_path())
    return (model.declared_exact(), camera.declared_exact()) if exact else (model, camera)
