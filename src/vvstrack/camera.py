"""Pinhole camera with lens distortion: projection of points of F_c to pixels, and its Jacobian.

Frames and pixels follow OpenCV: F_c is the optical frame (z forward, x right, y down) and pixel (0, 0)
is the centre of the top-left pixel. Distortion models are OpenCV's:

- ``plumb_bob`` (k1, k2, p1, p2, k3): ``cv2.projectPoints`` with 5 coefficients;
- ``rational_polynomial`` (k1, k2, p1, p2, k3, k4, k5, k6): ``cv2.projectPoints`` with 8;
- ``equidistant`` (k1, k2, k3, k4): ``cv2.fisheye.projectPoints``.
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from . import _core
from ._fields import check_number, load_yaml_mapping, read_text_file, require
from .exceptions import InputError

#: Number of distortion coefficients of each model.
DISTORTION_SIZES = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
#: Shorter coefficient lists a calibration file may give (none; OpenCV's k1 k2 p1 p2 without k3).
_FILE_COEFFICIENTS = {"plumb_bob": (0, 4), "rational_polynomial": (0,), "equidistant": (0,)}
#: The one-sigma assumed when a camera file gives no ``intrinsics_std``: what a good checkerboard
#: calibration leaves (fraction of the focal lengths, principal point [px], k1 and k2).
DEFAULT_FOCAL_STD = 0.005
DEFAULT_CENTRE_STD_PX = 2.0
DEFAULT_RADIAL_STD = 0.01
#: Entries of OpenCV's ``stdDeviationsIntrinsics`` (fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6 s1..s4 tx ty).
_OPENCV_STD_ENTRIES = 18


@dataclass(frozen=True)
class Camera:
    """Intrinsics and distortion of a calibrated camera.

    Args:
        fx, fy: focal lengths [px].
        cx, cy: principal point [px] (OpenCV convention).
        width, height: image size [px].
        distortion_model: ``plumb_bob``, ``rational_polynomial`` or ``equidistant``.
        distortion: coefficients of that model in OpenCV's order; missing trailing ones are zero.
        skew: ``K[0, 1]`` [px], zero for every usual calibration.
        name: camera name (from the calibration file, else empty).
        intrinsics_std: one-sigma of the intrinsics in OpenCV's ``stdDeviationsIntrinsics`` order (fx, fy,
            cx, cy [px], then the model's coefficients; missing trailing ones are zero; entries past the
            model's, such as OpenCV's thin-prism terms, are ignored), ``0`` for an exact camera, or None for
            the defaults of a good checkerboard calibration (0.5 % of fx and fy, 2 px on cx and cy, 0.01 on
            k1 and k2). Their effect on the estimate enters every covariance (:attr:`std_intrinsics`).

    Raises:
        InputError: non-positive focal length or size, unknown model, too many coefficients.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion_model: str = "plumb_bob"
    distortion: tuple[float, ...] = field(default=())
    skew: float = 0.0
    name: str = ""
    intrinsics_std: tuple[float, ...] | float | None = None
    _distortion_free: bool = field(default=False, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for key in ("fx", "fy", "cx", "cy", "skew"):
            check_number(getattr(self, key), "argument", f"camera {key}", positive=key in ("fx", "fy"))
        for key in ("width", "height"):
            size = check_number(getattr(self, key), "argument", f"camera {key}", positive=True)
            if size != int(size) or size > 100_000:
                raise InputError("argument", f"camera {key}", f"must be a whole number of pixels, got {size}")
        if self.distortion_model not in DISTORTION_SIZES:
            raise InputError(
                "argument",
                "distortion_model",
                f"{self.distortion_model!r} is not one of {sorted(DISTORTION_SIZES)}",
            )
        size = DISTORTION_SIZES[self.distortion_model]
        coefficients = tuple(float(c) for c in self.distortion)
        if len(coefficients) > size and any(coefficients[size:]):
            raise InputError(
                "argument",
                "distortion",
                f"{self.distortion_model} takes {size} coefficients, got {len(coefficients)} "
                "(thin-prism and tilt terms are not supported)",
            )
        if not all(np.isfinite(coefficients)):
            raise InputError("argument", "distortion", "coefficients must be finite")
        object.__setattr__(self, "distortion", (coefficients + (0.0,) * size)[:size])
        object.__setattr__(
            self, "_distortion_free", self.distortion_model != "equidistant" and not any(self.distortion)
        )
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "intrinsics_std", _intrinsics_std(self.intrinsics_std, size))

    @property
    def uses_default_std(self) -> bool:
        """No ``intrinsics_std`` was given: :attr:`std_intrinsics` are the documented defaults."""
        return self.intrinsics_std is None

    @property
    def std_intrinsics(self) -> np.ndarray:
        """(4 + coefficients,) one-sigma of fx, fy, cx, cy [px] and of each coefficient (defaults if none given)."""
        if self.intrinsics_std is not None:
            return np.array(self.intrinsics_std, dtype=float)
        std = np.zeros(4 + len(self.distortion))
        std[:4] = (
            DEFAULT_FOCAL_STD * self.fx,
            DEFAULT_FOCAL_STD * self.fy,
            DEFAULT_CENTRE_STD_PX,
            DEFAULT_CENTRE_STD_PX,
        )
        std[4:6] = DEFAULT_RADIAL_STD
        return std

    def declared_exact(self) -> Camera:
        """This camera with its intrinsics declared exact (``intrinsics_std: 0``), for simulations made with it."""
        return dataclasses.replace(self, intrinsics_std=0)

    def with_intrinsics(self, values: npt.ArrayLike, std: npt.ArrayLike | float | None = None) -> Camera:
        """This camera with (fx, fy, cx, cy, coefficients...) replaced by ``values`` and its one-sigma by ``std``."""
        v = np.asarray(values, dtype=float).reshape(-1)
        if v.size != 4 + len(self.distortion):
            raise InputError("argument", "intrinsics", f"expected {4 + len(self.distortion)} values, got {v.size}")
        return dataclasses.replace(
            self, fx=float(v[0]), fy=float(v[1]), cx=float(v[2]), cy=float(v[3]),
            distortion=tuple(float(c) for c in v[4:]), intrinsics_std=None if std is None else _std_tuple(std),
        )  # fmt: skip

    # -- loaders ------------------------------------------------------------------------------------

    @classmethod
    def from_file(cls, path: str | Path) -> Camera:
        """Load a ROS ``camera_calibration`` YAML or an OpenCV FileStorage YAML (``%YAML:1.0``).

        Raises:
            InputError: naming the file and the missing or wrong field.
        """
        path = Path(path)
        head = read_text_file(path)[:4096]  # UTF-8 text, or one line saying where it is not
        if head.lstrip().startswith("%YAML:1.0") or "!!opencv-matrix" in head:
            return cls._from_opencv_yaml(path)
        return cls._from_ros_yaml(path)

    @classmethod
    def from_camera_info(
        cls,
        k: npt.ArrayLike,
        d: npt.ArrayLike,
        distortion_model: str,
        width: int,
        height: int,
        source: str | Path = "camera_info",
        name: str = "",
    ) -> Camera:
        """The camera of a ROS ``sensor_msgs/CameraInfo`` (K row-major, D, distortion model, size).

        Raises:
            InputError: a bad matrix or an unknown distortion model, naming ``source``.
        """
        K = np.asarray(k, dtype=float).reshape(3, 3)
        model = distortion_model or "plumb_bob"
        return cls._from_parts(Path(source), K, model, np.asarray(d, dtype=float).reshape(-1), width, height, name)

    @classmethod
    def _from_ros_yaml(cls, path: Path) -> Camera:
        data = load_yaml_mapping(path)
        K = _matrix_field(require(data, "camera_matrix", path), 3, 3, path, "camera_matrix")
        model = data.get("distortion_model") or "plumb_bob"
        coefficients = np.zeros(0)
        if data.get("distortion_coefficients") is not None:
            coefficients = _matrix_field(data["distortion_coefficients"], 1, None, path, "distortion_coefficients")
        return cls._from_parts(
            path,
            K,
            str(model),
            coefficients.reshape(-1),
            require(data, "image_width", path),
            require(data, "image_height", path),
            str(data.get("camera_name") or ""),
            _std_field(data.get("intrinsics_std"), path),
        )

    @classmethod
    def _from_opencv_yaml(cls, path: Path) -> Camera:
        """A camera from an OpenCV FileStorage YAML file (``%YAML:1.0`` or ``%YAML 1.2``, ``!!opencv-matrix``).

        The file is read as YAML with the matrix tag understood, not by ``cv2.FileStorage``, which aborts
        the process on some damaged files. Keys are matched case-insensitively.
        """
        text = "\n".join(line for line in read_text_file(path).splitlines() if not line.startswith("%YAML"))
        try:
            data = yaml.load(text, Loader=_OpenCvLoader)  # noqa: S506 - a SafeLoader with one more tag
        except RecursionError:
            raise InputError(path, "YAML", "nested too deeply") from None
        except yaml.YAMLError as error:
            mark = getattr(error, "problem_mark", None)
            where = f"line {mark.line + 1}" if mark is not None else "YAML"
            raise InputError(
                path, where, f"not valid OpenCV FileStorage YAML ({getattr(error, 'problem', error)})"
            ) from None
        if not isinstance(data, dict):
            raise InputError(path, "top level", "must be a mapping of fields")
        data = {str(key).lower(): value for key, value in data.items()}
        K = _matrix_field(require(data, "camera_matrix", path), 3, 3, path, "camera_matrix")
        coefficients = np.zeros(0)
        if data.get("distortion_coefficients") is not None:
            distortion = data["distortion_coefficients"]
            coefficients = _matrix_field(distortion, 1, None, path, "distortion_coefficients", any_shape=True).reshape(
                -1
            )
        model = data.get("distortion_model")
        if model is None:
            if coefficients.size > 8:
                raise InputError(
                    path,
                    "distortion_coefficients",
                    f"{coefficients.size} coefficients (thin-prism or tilt models) are not supported",
                )
            model = "rational_polynomial" if coefficients.size == 8 else "plumb_bob"
        return cls._from_parts(
            path,
            K,
            str(model),
            coefficients,
            require(data, "image_width", path),
            require(data, "image_height", path),
            "",
            _std_field(data.get("intrinsics_std"), path),
        )

    @classmethod
    def _from_parts(
        cls,
        path: Path,
        K: np.ndarray,
        model: str,
        coefficients: np.ndarray,
        width: Any,
        height: Any,
        name: str,
        intrinsics_std: tuple[float, ...] | None = None,
    ) -> Camera:
        if not np.allclose(K[2], (0.0, 0.0, 1.0)) or abs(K[1, 0]) > 0.0:
            raise InputError(path, "camera_matrix", "is not an upper-triangular camera matrix with K[2] = (0, 0, 1)")
        if model not in DISTORTION_SIZES:
            raise InputError(path, "distortion_model", f"{model!r} is not one of {sorted(DISTORTION_SIZES)}")
        size = DISTORTION_SIZES[model]
        counts = _FILE_COEFFICIENTS[model]
        if (
            coefficients.size > size
            and np.any(coefficients[size:])
            or coefficients.size < size
            and coefficients.size not in counts
        ):
            allowed = " or ".join(str(c) for c in sorted({*counts, size}))
            raise InputError(
                path, "distortion_coefficients", f"{model} takes {allowed} coefficients, got {coefficients.size}"
            )
        try:
            return cls(
                fx=float(K[0, 0]),
                fy=float(K[1, 1]),
                cx=float(K[0, 2]),
                cy=float(K[1, 2]),
                width=_pixels(width, path, "image_width"),
                height=_pixels(height, path, "image_height"),
                distortion_model=model,
                distortion=tuple(float(c) for c in coefficients[:size]),
                skew=float(K[0, 1]),
                name=name,
                intrinsics_std=intrinsics_std,
            )
        except InputError as error:
            raise InputError(path, error.field, error.problem) from None

    def to_ros_yaml(self) -> str:
        """The camera as a ROS ``camera_calibration`` YAML text."""
        K = self.matrix.reshape(-1)
        P = np.hstack([self.matrix, np.zeros((3, 1))]).reshape(-1)
        fmt = ", ".join
        return (
            f"image_width: {self.width}\nimage_height: {self.height}\ncamera_name: {self.name or 'camera'}\n"
            f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: [{fmt(repr(float(x)) for x in K)}]\n"
            f"distortion_model: {self.distortion_model}\n"
            f"distortion_coefficients:\n  rows: 1\n  cols: {len(self.distortion)}\n"
            f"  data: [{fmt(repr(x) for x in self.distortion)}]\n"
            "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n"
            f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: [{fmt(repr(float(x)) for x in P)}]\n"
            + (
                ""
                if self.intrinsics_std is None
                else f"intrinsics_std: [{fmt(map(_yaml_float, self.intrinsics_std))}]\n"
            )
        )

    # -- projection ---------------------------------------------------------------------------------

    @property
    def matrix(self) -> np.ndarray:
        """The 3 x 3 camera matrix K."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points: npt.ArrayLike) -> np.ndarray:
        """Pixels (N, 2) of points (N, 3) given in F_c [m]; NaN for points not in front (z <= 0)."""
        return self.project_with_jacobian(points)[0]

    @cached_property
    def core(self) -> _core.Camera:
        """This camera in the compiled core (:mod:`vvstrack._core`), which does every projection."""
        return _core.Camera(
            self.fx, self.fy, self.cx, self.cy, self.skew, self.distortion_model, list(self.distortion),
            self.std_intrinsics.tolist(),
        )  # fmt: skip

    def project_with_jacobian(self, points: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Pixels and their Jacobian with respect to the point.

        Args:
            points: (N, 3) points in F_c [m].

        Returns:
            pixels: (N, 2) ``(u, v)`` [px]; NaN where z <= 0.
            jacobian: (N, 2, 3) ``d(u, v) / d(X, Y, Z)`` [px / m]; NaN where z <= 0.
        """
        P = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
        pixels, jacobian = self.core.project(P)
        return pixels, jacobian.reshape(-1, 2, 3)

    def normalised(self, pixels: npt.ArrayLike, iterations: int = 20) -> np.ndarray:
        """Undistorted normalised image coordinates (N, 2) ``(X/Z, Y/Z)`` of pixels (N, 2) [px].

        The inverse of :meth:`project` on the plane z = 1: the distortion is inverted by Newton's method
        on its analytic Jacobian (converges to machine precision inside the calibrated field of view).
        """
        uv = np.asarray(pixels, dtype=float).reshape(-1, 2)
        yd = (uv[:, 1] - self.cy) / self.fy
        xd = (uv[:, 0] - self.cx - self.skew * yd) / self.fx
        if self._distortion_free:
            return np.column_stack((xd, yd))
        xy = np.column_stack((xd, yd))
        target = xy.copy()
        for _ in range(iterations):
            distorted, jacobian = self.core.distort(xy)
            D = jacobian.reshape(-1, 2, 2)
            rx, ry = distorted[:, 0] - target[:, 0], distorted[:, 1] - target[:, 1]
            det = D[:, 0, 0] * D[:, 1, 1] - D[:, 0, 1] * D[:, 1, 0]
            dx = (D[:, 1, 1] * rx - D[:, 0, 1] * ry) / det
            dy = (D[:, 0, 0] * ry - D[:, 1, 0] * rx) / det
            xy[:, 0] -= dx
            xy[:, 1] -= dy
            if np.nanmax(np.abs(dx) + np.abs(dy), initial=0.0) < 1e-13:
                break
        return xy


def _std_tuple(value: Any) -> tuple[float, ...]:
    """``intrinsics_std`` as a tuple of floats: a list of non-negative numbers, or 0 (exact)."""
    if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
        if float(value) != 0.0:
            raise InputError("argument", "intrinsics_std", f"a single number can only be 0 (exact), got {value}")
        return ()
    values = np.asarray(value, dtype=float).reshape(-1) if not isinstance(value, str) else None
    if values is None or values.size < 4:
        raise InputError(
            "argument", "intrinsics_std", f"expected fx, fy, cx, cy and coefficients' sigmas, got {value!r}"
        )
    if not (np.all(np.isfinite(values)) and np.all(values >= 0)):
        raise InputError("argument", "intrinsics_std", "every standard deviation must be finite and non-negative")
    return tuple(float(x) for x in values)


def _intrinsics_std(value: Any, size: int) -> tuple[float, ...] | None:
    """A camera's ``intrinsics_std`` checked and sized to fx, fy, cx, cy and ``size`` coefficients (None: defaults)."""
    if value is None:
        return None
    try:
        std = _std_tuple(value)
    except InputError:
        raise
    except (TypeError, ValueError):
        raise InputError("argument", "intrinsics_std", f"expected a list of numbers or 0, got {value!r}") from None
    if len(std) > _OPENCV_STD_ENTRIES:
        raise InputError("argument", "intrinsics_std", f"at most {_OPENCV_STD_ENTRIES} entries, got {len(std)}")
    return (std + (0.0,) * (4 + size))[: 4 + size]


def _yaml_float(x: float) -> str:
    """A float as YAML 1.1 reads it back as one (``1e-09`` is a string to PyYAML, ``1.0e-09`` a number)."""
    text = repr(float(x))
    mantissa, _, exponent = text.partition("e")
    if exponent:
        mantissa = mantissa if "." in mantissa else mantissa + ".0"
        return f"{mantissa}e{exponent if exponent[0] in '+-' else '+' + exponent}"
    return text


def _std_field(value: Any, path: Path) -> tuple[float, ...] | float | None:
    """A camera file's ``intrinsics_std``: a list, a ``{rows, cols, data}`` matrix, 0, or absent (None).

    A number PyYAML reads as text (``1e-3``: YAML 1.1 wants ``1.0e-3``) is taken as the number it spells.
    """

    def number(x: Any, field: str) -> float:
        if isinstance(x, str):
            with contextlib.suppress(ValueError):
                x = float(x)
        return check_number(x, path, field)

    if value is None:
        return None
    if isinstance(value, dict):
        value = value.get("data")
    if isinstance(value, (list, tuple)):
        return tuple(number(x, f"intrinsics_std[{i}]") for i, x in enumerate(value))
    return number(value, "intrinsics_std")


def _pixels(value: Any, path: Path, field: str) -> int:
    """An image size: a whole, positive number of pixels."""
    size = check_number(value, path, field, positive=True)
    if size != int(size) or size > 100_000:
        raise InputError(path, field, f"must be a whole number of pixels, got {size}")
    return int(size)


class _OpenCvLoader(yaml.SafeLoader):
    """PyYAML's safe loader that also reads OpenCV's ``!!opencv-matrix`` mappings (rows, cols, dt, data)."""


_OpenCvLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", yaml.SafeLoader.construct_mapping)


def _matrix_field(
    value: Any, rows: int, cols: int | None, path: Path, field: str, *, any_shape: bool = False
) -> np.ndarray:
    """A ROS YAML or OpenCV matrix ``{rows, cols, data}`` (or a plain list) as an array.

    With ``any_shape``, a vector given as one row or one column is accepted (distortion coefficients).
    """
    data = value.get("data") if isinstance(value, dict) else value
    if not isinstance(data, (list, tuple)):
        raise InputError(path, field, "expected a mapping with rows, cols and data")
    numbers = np.array([check_number(x, path, f"{field}.data[{i}]") for i, x in enumerate(data)])
    expected_cols = cols if cols is not None else max(numbers.size, 1)
    if isinstance(value, dict):
        declared = (value.get("rows", rows), value.get("cols", expected_cols))
        if cols is not None and tuple(declared) != (rows, cols):
            raise InputError(path, field, f"expected {rows} x {cols}, got {declared[0]} x {declared[1]}")
        if any_shape:
            if not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in declared):
                raise InputError(path, field, f"rows and cols must be counts, got {declared[0]} x {declared[1]}")
            if 1 not in declared or declared[0] * declared[1] != numbers.size:
                raise InputError(
                    path, field, f"expected one row or column of {numbers.size}, got {declared[0]} x {declared[1]}"
                )
    if numbers.size != rows * expected_cols:
        raise InputError(path, field + ".data", f"expected {rows * expected_cols} numbers, got {numbers.size}")
    return numbers.reshape(rows, expected_cols)
