"""vvstrack: configuration of articulated objects from a monocular camera and ring markers.

The core: :class:`ArticulatedModel` (URDF + markers), :class:`Camera` (intrinsics and distortion) and
:class:`Estimator` (virtual visual servoing, paper or converged mode), which returns a :class:`State`
with a :class:`Status`; :class:`Tracker` runs the ring detector, the naming of the rings and the
estimator on images and returns a :class:`TrackResult`.
"""

from .camera import Camera
from .estimate import AdaptiveGain, Estimator, RigidBaseline, State, cramer_rao_bound
from .exceptions import InputError, VvstrackError
from .markers_file import Marker, VirtualJoint
from .model import ArticulatedModel
from .status import Status
from .track import ObjectsTracker, Tracker, TrackResult

__version__ = "0.3.0"

__all__ = [
    "AdaptiveGain",
    "ArticulatedModel",
    "Camera",
    "Estimator",
    "InputError",
    "Marker",
    "ObjectsTracker",
    "RigidBaseline",
    "State",
    "Status",
    "TrackResult",
    "Tracker",
    "VirtualJoint",
    "VvstrackError",
    "__version__",
    "cramer_rao_bound",
]
