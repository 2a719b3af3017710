"""The Tracker: images in, configurations out (detector -> associator -> estimator), over a stream.

While the estimate holds, each frame re-measures the last rings where the model predicts them, names
them by prediction and updates the estimator; markers the estimator rejects lose their name, so a wrong
name is not carried to the next frame. At the start, and whenever the estimate is lost or ambiguous,
it searches the whole image, names the rings with no prior (start-up search, within its budget) and
restarts the estimator from that solution. An ``ambiguous`` naming is reported as such and not used.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import numpy.typing as npt

from .camera import Camera
from .detect.detections import Detections
from .detect.rings import RingDetector
from .estimate import Estimator, State
from .exceptions import InputError
from .model import ArticulatedModel
from .naming import Association, Associator
from .status import Status


@dataclass(frozen=True)
class TrackResult:
    """What one frame gave.

    Attributes:
        state: the estimate (:class:`~vvstrack.State`).
        detections: the rings found in the frame.
        names: per detection, the marker it was named after, or None.
        association: the start-up search's answer when one ran this frame, else None.
    """

    state: State
    detections: Detections
    names: tuple[str | None, ...]
    association: Association | None = None

    @property
    def status(self) -> Status:
        """The estimate's status."""
        return self.state.status

    #: The extra columns of :meth:`detection_rows`, as the detections CSV names them.
    DETECTION_COLUMNS = ("quality", "x", "y", "z")

    def detection_rows(self) -> tuple[list[tuple[str, float, float]], list[list[float]]]:
        """Rows ``(name or "", u, v)`` of the detections and their :attr:`DETECTION_COLUMNS` (detections CSV)."""
        rings = self.detections
        rows = [(name or "", float(u), float(v)) for name, (u, v) in zip(self.names, rings.centres)]
        extras = np.column_stack((rings.quality, rings.positions[:, 0])) if len(rings) else np.zeros((0, 4))
        return rows, extras.tolist()

    def named(self) -> dict[str, tuple[float, float]]:
        """Marker name -> (u, v) [px] of the named detections."""
        return {n: (float(u), float(v)) for n, (u, v) in zip(self.names, self.detections.centres) if n is not None}


class Tracker:
    """Configuration of an articulated object from images, frame after frame.

    Args:
        model: the articulated model (its markers file gives the rings' size and ratio).
        camera: the calibrated camera.
        estimator: the estimator (default: :class:`vvstrack.Estimator` in converged mode, with the pixel
            noise estimated from the fits).
        detector: ring detector (default: one for the model's rings, with 3D).
        associator: naming (default: :class:`~vvstrack.naming.Associator` with its defaults).

    Raises:
        InputError: markers of different types or sizes (one detector serves one ring design), or a
            marker type other than ``whycon`` rings.
    """

    def __new__(cls, model: ArticulatedModel | Sequence[ArticulatedModel], *args: Any, **kwargs: Any) -> Any:
        """One object, or several: ``Tracker([model_a, model_b], camera)`` is an :class:`ObjectsTracker`."""
        if isinstance(model, (list, tuple)):
            return ObjectsTracker(model, *args, **kwargs)
        return super().__new__(cls)

    def __init__(
        self,
        model: ArticulatedModel,
        camera: Camera,
        *,
        estimator: Estimator | None = None,
        detector: RingDetector | None = None,
        associator: Associator | None = None,
    ) -> None:
        self.model = model
        self.camera = camera
        self.detector = detector or ring_detector([model], camera)
        self.associator = associator or Associator(model, camera)
        self.estimator = estimator or Estimator(model, camera)
        self.last: TrackResult | None = None
        #: seconds spent in each stage since construction: detect, name, estimate
        self.timing = {"detect": 0.0, "name": 0.0, "estimate": 0.0}
        #: while rings are left unnamed and markers missing, search again at most this often [frames]
        self.reacquire_frames = 15
        #: while tracking, the whole image is searched for missing rings every this many frames
        self.search_every = 3
        #: the CPU time [s] a tracked frame's start-up search for missing rings may take (a large model's
        #: whole search takes far longer: it is cut short, and the frame keeps its tracked naming)
        self.reacquire_budget_s = 0.05
        self._frame = 0
        self._since_search = 0
        self._was_missing = False
        self._unnamed_at_search = 0

    def reset(self) -> None:
        """Forget the stream; the next frame starts with a full search."""
        self.estimator.reset()
        self.last = None

    def process(self, image: npt.ArrayLike, t: float) -> TrackResult:
        """Detect, name and estimate on one image taken at time ``t`` [s]."""
        p = len(self.model.marker_names)
        start = time.perf_counter()
        last = self.last
        if self._tracking() and last is not None and np.all(np.isfinite(last.detections.outer)):
            predicted = self.associator.predict(last.state.q)
            where = [
                predicted[self.model.marker_index[name]] if name is not None else centre
                for name, centre in zip(last.names, last.detections.centres)
            ]
            # rings not seen last frame are looked for in the whole image every few frames only
            self._frame += 1
            expected = p if self._frame % self.search_every == 0 else len(last.detections)
            detections = self.detector.track(image, last.detections, expected=expected, predicted=np.array(where))
        else:
            detections = self.detector.detect(image, expected=p)
        self.timing["detect"] += time.perf_counter() - start
        return self.process_detections(detections, t)

    def process_named(self, named: dict[str, tuple[float, float]], t: float) -> TrackResult:
        """Estimate from detections a detector already named (marker name -> (u, v) [px]).

        The naming is trusted as given except for what the estimator rejects; the stream continues
        with prediction for later unnamed frames.
        """
        start = time.perf_counter()
        state = self.estimator.update(named, t)
        self.timing["estimate"] += time.perf_counter() - start
        detections = Detections.from_centres(np.array(list(named.values()), dtype=float).reshape(-1, 2))
        self.last = TrackResult(state, detections, _without(tuple(named), state.rejected))
        return self.last

    def process_detections(self, detections: Detections, t: float) -> TrackResult:
        """Name and estimate from one frame's unnamed detections (e.g. :meth:`Detections.from_centres`)."""
        if self._tracking():
            assert self.last is not None
            start = time.perf_counter()
            names, withheld = self.associator.track(detections.centres, self.last.state.q, self._unsure())
            named = {n: c for n, c in zip(names, detections.centres) if n is not None}
            self.timing["name"] += time.perf_counter() - start
            if len(named) >= 3:
                start = time.perf_counter()
                state = self.estimator.update(named, t, withheld=withheld)
                self.timing["estimate"] += time.perf_counter() - start
                if state.status.has_estimate:
                    self.last = TrackResult(state, detections, _without(names, state.rejected))
                    self._reacquire(detections, t)
                    return self.last
                self.estimator.reset()  # a tracked naming that no longer fits: search this very frame
        return self._search(detections, t)

    def _unsure(self) -> list[int]:
        """Markers whose prediction the last estimate does not fix, unless named in the last frame.

        They move with a joint no ring observed (where it went while hidden is unknown) or one that no
        residual checked (a wrist seen through one ring may be in its other solution): a ring coming
        into view near such a prediction may be another marker's, so the tracker's prediction does not
        name it (the growth of :meth:`Associator.extend` does, over-determined). A ring named in the
        last frame is followed.
        """
        assert self.last is not None
        state = self.last.state
        if not state.unobserved and not state.unchecked:
            return []
        model = self.model
        columns = [model.parameter_names.index(name) for name in state.unobserved + state.unchecked]
        named = {model.marker_index[name] for name in self.last.names if name is not None}
        moved = np.flatnonzero(model.marker_support[:, columns].any(axis=1))
        return [int(m) for m in moved if m not in named]

    def _reacquire(self, detections: Detections, t: float) -> None:
        """Search again when rings are left unnamed while markers are missing.

        A marker may have come back far from its prediction (its joint moved while it was hidden). On
        the first such frame, whenever a ring more is left unnamed, and every ``reacquire_frames``
        frames, the links none of whose rings is named are grown from the estimate
        (:meth:`Associator.extend`), or when that names nothing the start-up search runs on the frame;
        a consistent naming that explains more markers replaces the tracked one.
        """
        assert self.last is not None
        names = self.last.names
        self._since_search += 1
        missing = len(self.model.marker_names) - sum(name is not None for name in names)
        unnamed = sum(name is None for name in names)
        first = not self._was_missing
        self._was_missing = bool(missing and unnamed)
        more = unnamed > self._unnamed_at_search  # a ring came into view since the last search
        if not self._was_missing or (not first and not more and self._since_search < self.reacquire_frames):
            self._unnamed_at_search = min(self._unnamed_at_search, unnamed)
            return
        self._since_search = 0
        self._unnamed_at_search = unnamed
        start = time.perf_counter()
        # first the links none of whose rings is named, grown from the estimate; else the whole search
        association = self.associator.extend(detections, names, self.last.state.q)
        if association is None:  # within its own budget: the frame is tracked already
            association = self.associator.search(detections, self.reacquire_budget_s, strict=True)
        self.timing["name"] += time.perf_counter() - start
        better = sum(n is not None for n in association.names) > sum(n is not None for n in names)
        if association.status is Status.OK and association.q is not None and better:
            start = time.perf_counter()
            estimator = self.estimator
            estimator.rename(association.q)  # the filter keeps its motion when the naming's q is close
            state = estimator.update(association.named(detections.centres), t, withheld=association.ambiguous_markers)
            self.timing["estimate"] += time.perf_counter() - start
            if state.status.has_estimate:
                self.last = TrackResult(state, detections, _without(association.names, state.rejected), association)

    def _tracking(self) -> bool:
        return self.last is not None and self.last.state.status.has_estimate

    def _search(self, detections: Detections, t: float) -> TrackResult:
        self._since_search = 0
        start = time.perf_counter()
        association = self.associator.search(detections)
        self.timing["name"] += time.perf_counter() - start
        start = time.perf_counter()
        try:
            if association.status is Status.OK and association.q is not None:
                self.estimator.reset(association.q)
                state = self.estimator.update(
                    association.named(detections.centres), t, withheld=association.ambiguous_markers
                )
                names = _without(association.names, state.rejected) if state.status.has_estimate else association.names
                self.last = TrackResult(state, detections, names, association)
                return self.last
            state = self.estimator.update({}, t)
            if association.status is Status.AMBIGUOUS:
                reason = (
                    f"the rings can be named in two ways that fit as well (chi2 gap {association.runner_up_chi2:.1f})"
                )
                state = state._replace(status=Status.AMBIGUOUS, reasons=(reason,))
            elif not association.complete:
                state = state._replace(reasons=("the naming search ran out of its budget; it goes on next frame",))
            elif len(detections) >= 3:
                state = state._replace(reasons=("no naming of the rings fits the model",))
            self.last = TrackResult(state, detections, (None,) * len(detections), association)
            return self.last
        finally:
            self.timing["estimate"] += time.perf_counter() - start


def _without(names: tuple[str | None, ...], rejected: tuple[str, ...]) -> tuple[str | None, ...]:
    """The names with the rejected markers unnamed."""
    if not rejected:
        return names
    return tuple(None if name in rejected else name for name in names)


def ring_detector(models: Sequence[ArticulatedModel], camera: Camera) -> RingDetector:
    """The ring detector for the models' rings (one design: WhyCon rings of one size and ratio).

    Raises:
        InputError: rings of several designs, or a marker type other than ``whycon``.
    """
    designs = Counter((m.type, m.outer_diameter, m.inner_diameter) for model in models for m in model.markers)
    source = models[0].source if len(models) == 1 else "markers files"
    if len(designs) > 1:
        raise InputError(source, "markers", f"one ring design is supported, found {sorted(designs)}")
    kind, outer, inner = next(iter(designs))
    if kind != "whycon":
        raise InputError(source, "markers.type", f"the ring detector reads 'whycon' rings, not {kind!r}")
    return RingDetector(inner / outer, camera=camera, outer_diameter=outer)


def check_object_names(models: Sequence[ArticulatedModel]) -> None:
    """Refuse two objects with one robot name (their files and topics are named after it)."""
    names = [model.robot_name for model in models]
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise InputError("markers files", "robot", f"two objects are named {twice[0]!r}: their outputs would collide")


class ObjectsTracker:
    """Several objects in one stream, with identical rings: one detector, one naming, an estimate each.

    Each frame's rings are named object by object: the objects being tracked first (each by its own
    prediction), then those to be found (each by its start-up search), each among the rings no object
    before it named, so that no ring is named twice. Each object has its own :class:`Tracker` (its
    estimator, its state, its losses): an object that is lost searches only the rings the others left,
    and never takes a ring from them.

    Args:
        models: the objects, with distinct robot names (their outputs are keyed by them).
        camera: the camera.
        pixel_sigma: the detector's noise per coordinate [px] if known (default: each estimator measures it).

    Raises:
        InputError: two objects with one robot name, or rings of different designs.
    """

    def __init__(self, models: Sequence[ArticulatedModel], camera: Camera, *, pixel_sigma: float | None = None) -> None:
        if not models:
            raise InputError("argument", "models", "at least one object is needed")
        check_object_names(models)
        self.models = tuple(models)
        self.camera = camera
        self.detector = ring_detector(models, camera)
        #: One tracker per object, by robot name, in the models' order.
        self.trackers = {
            model.robot_name: Tracker(
                model, camera, detector=self.detector, estimator=Estimator(model, camera, pixel_sigma=pixel_sigma)
            )
            for model in models
        }
        self.last: dict[str, TrackResult] = {}
        #: while every object is tracked, the whole image is searched for missing rings every this many frames
        self.search_every = 3
        #: seconds spent detecting since construction (each object's tracker counts its naming and estimate)
        self.timing = {"detect": 0.0}
        self._frame = 0
        self._detections: Detections | None = None  # the last frame's rings, and who each was named for
        self._owners: list[tuple[str, str] | None] = []

    def reset(self) -> None:
        """Forget the stream for every object."""
        for tracker in self.trackers.values():
            tracker.reset()
        self.last = {}
        self._detections, self._owners = None, []

    def process(self, image: npt.ArrayLike, t: float) -> dict[str, TrackResult]:
        """Detect, name and estimate every object on one image (robot name -> result).

        While every object is tracked, the rings are re-measured where each model predicts them, and the
        whole image is searched for missing ones every ``search_every`` frames, as :class:`Tracker` does;
        otherwise the whole image is searched.
        """
        start = time.perf_counter()
        expected = sum(len(model.markers) for model in self.models)
        tracked = {name for name, tracker in self.trackers.items() if tracker._tracking() and tracker.last is not None}
        keep = [k for k, owner in enumerate(self._owners) if owner is not None and owner[0] in tracked]
        if self._detections is not None and keep:
            previous = self._detections.subset(np.array(keep, dtype=int))
            where = np.empty((len(keep), 2))
            predictions = {name: self.trackers[name].associator.predict(self.trackers[name].last.state.q)
                           for name in tracked}  # fmt: skip
            for row, k in enumerate(keep):
                name, marker = self._owners[k]
                where[row] = predictions[name][self.trackers[name].model.marker_index[marker]]
            # the tracked objects' rings are re-measured where predicted (the same measurement whatever the
            # other objects do); the whole image is searched too when an object is missing, else every few frames
            self._frame += 1
            search = len(tracked) < len(self.trackers) or self._frame % self.search_every == 0
            detections = self.detector.track(
                image, previous, expected=expected if search else len(keep), predicted=where
            )
        else:
            detections = self.detector.detect(image, expected=expected)
        self.timing["detect"] += time.perf_counter() - start
        return self.process_detections(detections, t)

    def process_detections(self, detections: Detections, t: float) -> dict[str, TrackResult]:
        """Name and estimate every object from one frame's rings (robot name -> result, its own rings)."""
        owners: list[tuple[str, str] | None] = [None] * len(detections)  # (object, marker) of each ring
        order = sorted(self.trackers, key=lambda name: not self.trackers[name]._tracking())  # tracked first
        results = {}
        for name in order:
            free = np.array([k for k, owner in enumerate(owners) if owner is None], dtype=int)
            result = self.trackers[name].process_detections(detections.subset(free), t)
            for k, marker in zip(free, result.names):
                if marker is not None:
                    owners[k] = (name, marker)
            results[name] = result
        self.last = {name: results[name] for name in self.trackers}
        usable = len(detections) and np.all(np.isfinite(detections.outer))  # measured rings, not bare centres
        self._detections, self._owners = (detections, owners) if usable else (None, [])
        return self.last

    def process_named(self, named: dict[str, dict[str, tuple[float, float]]], t: float) -> dict[str, TrackResult]:
        """Estimate each object from detections already named: robot name -> (marker name -> (u, v))."""
        self.last = {name: tracker.process_named(named.get(name, {}), t) for name, tracker in self.trackers.items()}
        return self.last
