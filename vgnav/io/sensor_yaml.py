"""Reading, validating and writing the YAML files of a flight directory.

Covers the EuRoC ``sensor.yaml`` files (imu0, cam0), our optional
``baro0/sensor.yaml`` and ``flight.yaml``. EuRoC files written by OpenCV may
start with a ``%YAML:1.0`` line (rejected by PyYAML); it is dropped before
parsing, and OpenCV's ``!!opencv-matrix`` tag is read as a plain mapping. A key
repeated in any mapping is an error (PyYAML alone keeps the last one), and
values are checked against physical bounds (module constants such as
:data:`GYRO_NOISE_DENSITY_MAX`, stated in each message). Every problem raises
:class:`~vgnav.errors.FormatError` naming the file, the line of the offending key
and the key.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vgnav.errors import FormatError
from vgnav.flight import CameraInfo, GeodeticOrigin, ImuNoise

#: Tolerance on ``R^T R - I`` and ``det R - 1`` for T_BS (EuRoC prints ~12 digits).
RIGID_TOL = 1e-5

#: ``camera_model`` values read (vgnav's camera is a pinhole, :mod:`vgnav.vision.camera`).
CAMERA_MODELS = ("pinhole",)
#: ``distortion_model`` values read: OpenCV's radial-tangential (k1, k2, p1, p2).
DISTORTION_MODELS = ("radtan",)
#: Other spellings of a supported distortion model (EuRoC writes ``radial-tangential``).
DISTORTION_ALIASES = {"radial-tangential": "radtan"}
_UNSUPPORTED_DISTORTION = {
    m: "vgnav's camera model is pinhole with radial-tangential distortion only; "
       "re-calibrate with radtan" for m in ("equidistant", "equi", "fov", "kannala-brandt",
                                             "kannala_brandt")}
_UNSUPPORTED_CAMERA = {
    m: "vgnav's camera model is pinhole only" for m in ("omni", "ds", "eucm", "double-sphere",
                                                       "fisheye", "kannala-brandt")}

# Physical bounds on sensor.yaml values: generous (one to three orders of magnitude
# beyond any real MEMS/tactical sensor), so a value beyond them is a unit or typing
# error, never a real sensor. Each error message states the bound.
#: Upper bound on ``gyroscope_noise_density`` [rad/s/sqrt(Hz)] (ADIS16448: 1.7e-4).
GYRO_NOISE_DENSITY_MAX = 1.0
#: Upper bound on ``gyroscope_random_walk`` [rad/s^2/sqrt(Hz)] (ADIS16448: 1.9e-5).
GYRO_RANDOM_WALK_MAX = 1.0
#: Upper bound on ``accelerometer_noise_density`` [m/s^2/sqrt(Hz)] (ADIS16448: 2e-3).
ACCEL_NOISE_DENSITY_MAX = 10.0
#: Upper bound on ``accelerometer_random_walk`` [m/s^3/sqrt(Hz)] (ADIS16448: 3e-3).
ACCEL_RANDOM_WALK_MAX = 10.0
#: Upper bound on an IMU's ``rate_hz`` [Hz] (rate_hz must be in (0, this]).
IMU_RATE_MAX_HZ = 100_000.0
#: Upper bound on a camera's ``rate_hz`` [Hz].
CAMERA_RATE_MAX_HZ = 10_000.0
#: Upper bound on the length of T_BS's translation [m] (sensor to body origin).
TBS_TRANSLATION_MAX_M = 100.0
#: Upper bound on a camera's focal lengths fu, fv [px].
FOCAL_MAX_PX = 1.0e6
#: Upper bound on a camera's width and height [px].
RESOLUTION_MAX_PX = 100_000

#: Largest accepted YAML file [bytes] (a sensor.yaml is ~1 KiB; bounds memory).
YAML_MAX_BYTES = 1024 * 1024

_OPENCV_DIRECTIVE = re.compile(r"^%YAML[:\s]")
_FLOAT_TEXT = re.compile(r"^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?$")


class _DuplicateKey(yaml.MarkedYAMLError):
    """A mapping repeats a key (PyYAML would silently keep the last value)."""

    def __init__(self, key: str, first_line: int, mark: yaml.Mark) -> None:
        super().__init__(problem=f"duplicate key '{key}'", problem_mark=mark)
        self.key = key
        self.first_line = first_line


_MERGE_TAG = "tag:yaml.org,2002:merge"


class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys and reads OpenCV's ``!!opencv-matrix`` as a
    mapping."""

    def construct_mapping(self, node: yaml.Node, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _value in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == _MERGE_TAG:
                    continue
                key = self.construct_object(key_node)
                try:
                    first = seen.get(key)
                except TypeError:  # unhashable: the base class reports it
                    continue
                if first is not None:
                    raise _DuplicateKey(str(key_node.value), first, key_node.start_mark)
                seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def _construct_opencv(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
    return loader.construct_mapping(node, deep=True)


_Loader.add_constructor("tag:yaml.org,2002:opencv-matrix", _construct_opencv)


@dataclass(frozen=True)
class YamlDoc:
    """A parsed YAML mapping with the line of each top-level key.

    Attributes:
        path: the file.
        data: the mapping.
        lines: top-level key -> 1-based line number in the file.
    """

    path: Path
    data: dict
    lines: dict

    def line(self, key: str) -> int | None:
        """Line of ``key`` (None when absent)."""
        return self.lines.get(key)

    def error(self, key: str | None, message: str) -> FormatError:
        """A FormatError at ``key`` (its line when present)."""
        return FormatError(self.path, message, line=self.lines.get(key) if key else None,
                           field=key)


def load_yaml(path: str | Path) -> YamlDoc:
    """Parse a YAML mapping file (empty file -> empty mapping).

    Raises:
        FormatError: a missing, unreadable (directory, symbolic-link loop, permission,
            not a regular file) or oversized (> :data:`YAML_MAX_BYTES`) file, a NUL
            byte, non-UTF-8 text, a YAML syntax error (with its line), a key repeated
            in a mapping (at the repeat's line), or a top level that is not a mapping.
    """
    from vgnav.io.csvio import open_regular_file

    path = Path(path)
    with open_regular_file(path) as fh:
        try:
            raw = fh.read(YAML_MAX_BYTES + 1)
        except OSError as exc:
            raise FormatError(path, f"cannot read file: {exc.strerror or exc}") from None
    if len(raw) > YAML_MAX_BYTES:
        raise FormatError(path, f"larger than {YAML_MAX_BYTES // 1024} KiB: not a sensor or "
                                "flight description")
    nul = raw.find(b"\0")
    if nul >= 0:
        raise FormatError(path, "NUL byte: not a text file", line=raw[:nul].count(b"\n") + 1)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FormatError(path, "not UTF-8 text", line=raw[:exc.start].count(b"\n") + 1) \
            from None
    lines = text.splitlines()
    if lines and _OPENCV_DIRECTIVE.match(lines[0]):
        # OpenCV writes "%YAML:1.0", which PyYAML rejects; comment it out (keeps line numbers).
        text = "\n".join(["#" + lines[0]] + lines[1:])
    loader = _Loader(text)
    node = None
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except _DuplicateKey as exc:
        line = exc.problem_mark.line + 1
        parent = _top_key_around(node, exc.problem_mark.line)
        where = f" in '{parent}'" if parent is not None and parent != exc.key else ""
        raise FormatError(path, f"duplicate key '{exc.key}'{where} (first on line "
                                f"{exc.first_line}); each key may appear only once",
                          line=line, field=parent if parent is not None else exc.key) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        what = " ".join(str(exc.problem or exc).split())
        raise FormatError(path, f"invalid YAML: {what}", line=line) from None
    except yaml.YAMLError as exc:
        raise FormatError(path, f"invalid YAML: {' '.join(str(exc).split())}") from None
    finally:
        loader.dispose()
    if data is None:
        return YamlDoc(path, {}, {})
    if not isinstance(data, dict):
        raise FormatError(path, f"expected a mapping of keys at the top level, got "
                                f"{type(data).__name__}", line=1)
    key_lines: dict = {}
    if isinstance(node, yaml.MappingNode):
        for k, _v in node.value:
            if isinstance(k, yaml.ScalarNode):
                key_lines.setdefault(k.value, k.start_mark.line + 1)
    return YamlDoc(path, data, key_lines)


def _top_key_around(node: yaml.Node | None, line0: int) -> str | None:
    """The top-level key whose entry holds 0-based line ``line0``: the last one starting
    on or before it (None if none)."""
    if not isinstance(node, yaml.MappingNode):
        return None
    found = None
    for k, _v in node.value:
        if isinstance(k, yaml.ScalarNode) and k.start_mark.line <= line0:
            found = str(k.value)
    return found


# --------------------------------------------------------------------- values


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def as_float(doc: YamlDoc, key: str, value: Any, *, what: str = "a number") -> float:
    """A finite float from a YAML value (numeric strings such as ``1e-4`` accepted:
    PyYAML reads exponents without a dot as strings)."""
    if isinstance(value, str) and _FLOAT_TEXT.match(value.strip()):
        value = float(value)
    if not _is_number(value):
        raise doc.error(key, f"expected {what}, got {_describe(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise doc.error(key, f"expected {what} (finite), got {value!r}")
    return x


def _describe(v: Any) -> str:
    if v is None:
        return "nothing (null)"
    text = " ".join(repr(v).split())
    if len(text) > 40:
        text = text[:37] + "..."
    return f"{type(v).__name__} {text}"


def require(doc: YamlDoc, key: str, *, hint: str = "") -> Any:
    """The value of a required key."""
    if key not in doc.data:
        raise doc.error(key, f"missing required key '{key}'" + (f" ({hint})" if hint else ""))
    return doc.data[key]


def number(doc: YamlDoc, key: str, *, required: bool = True, minimum: float | None = None,
           positive: bool = False, default: float | None = None,
           maximum: float | None = None, unit: str = "") -> float | None:
    """A numeric key, checked against ``minimum`` (inclusive) / ``positive`` (> 0) and
    ``maximum`` (inclusive; the message states it, in ``unit``)."""
    if key not in doc.data:
        if required:
            raise doc.error(key, f"missing required key '{key}'")
        return default
    x = as_float(doc, key, doc.data[key])
    if positive and not x > 0:
        raise doc.error(key, f"must be > 0, got {x!r}")
    if minimum is not None and x < minimum:
        raise doc.error(key, f"must be >= {minimum:g}, got {x!r}")
    if maximum is not None and x > maximum:
        u = f" {unit}" if unit else ""
        raise doc.error(key, f"{x!r}{u} is above the physical bound {maximum:g}{u} "
                             "(a unit or typing error?)")
    return x


def number_list(doc: YamlDoc, key: str, n: int, *, hint: str = "") -> list[float]:
    """A required list of exactly ``n`` finite numbers."""
    value = require(doc, key, hint=hint)
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise doc.error(key, f"expected a list of {n} numbers{' ' + hint if hint else ''}, "
                             f"got {_describe(value)}")
    return [as_float(doc, key, v, what=f"a list of {n} numbers") for v in value]


def choice(doc: YamlDoc, key: str, allowed: tuple[str, ...], *, required: bool = True,
           aliases: dict[str, str] | None = None, known: dict[str, str] | None = None
           ) -> str | None:
    """A string key whose value (case-insensitive) is one of ``allowed``.

    Args:
        aliases: other spellings accepted for an allowed value (e.g. EuRoC's
            ``radial-tangential`` for ``radtan``); the allowed value is returned.
        known: values that are recognised but not supported, each with the reason
            (the error then says so instead of "expected one of").
    """
    aliases = aliases or {}
    spelled = tuple(allowed) + tuple(a for a in aliases if a not in allowed)
    if key not in doc.data:
        if required:
            raise doc.error(key, f"missing required key '{key}' (expected one of "
                                 f"{', '.join(spelled)})")
        return None
    v = doc.data[key]
    w = v.strip().lower() if isinstance(v, str) else None
    if w in allowed:
        return w
    if w in aliases:
        return aliases[w]
    if known and w in known:
        raise doc.error(key, f"'{v.strip()}' is not supported: {known[w]} (supported: "
                             f"{', '.join(spelled)})")
    raise doc.error(key, f"expected one of {', '.join(spelled)}, got {_describe(v)}")


def transform(doc: YamlDoc, key: str = "T_BS", *,
              max_translation: float | None = TBS_TRANSLATION_MAX_M) -> np.ndarray:
    """A required rigid 4x4 transform ``{rows: 4, cols: 4, data: [16 numbers]}`` (row-major).

    A plain nested 4x4 list is accepted too. The matrix is returned verbatim
    (not re-orthonormalised) after checking that every entry is finite, R^T R = I,
    det R = +1, last row 0 0 0 1 and (unless ``max_translation`` is None)
    |t| <= ``max_translation`` [m].
    """
    value = require(doc, key, hint="a 4x4 matrix {rows: 4, cols: 4, data: [16 numbers]}")
    if isinstance(value, dict):
        for k in ("rows", "cols", "data"):
            if k not in value:
                raise doc.error(key, f"missing '{k}' (expected rows: 4, cols: 4, data: "
                                     "[16 numbers])")
        if value["rows"] != 4 or value["cols"] != 4:
            raise doc.error(key, f"must be 4x4, got rows: {value['rows']!r}, "
                                 f"cols: {value['cols']!r}")
        data = value["data"]
        if not isinstance(data, (list, tuple)) or len(data) != 16:
            raise doc.error(key, f"'data' must list 16 numbers (row-major 4x4), "
                                 f"got {_describe(data)}")
    elif isinstance(value, (list, tuple)) and len(value) == 4 and all(
            isinstance(r, (list, tuple)) and len(r) == 4 for r in value):
        data = [x for r in value for x in r]
    else:
        raise doc.error(key, f"expected a 4x4 matrix {{rows: 4, cols: 4, data: [16 numbers]}}, "
                             f"got {_describe(value)}")
    m = np.array([as_float(doc, key, x, what="16 numbers in 'data'") for x in data],
                 dtype=np.float64).reshape(4, 4)
    check_rigid(doc, key, m)
    if max_translation is not None:
        t = math.hypot(*(float(x) for x in m[:3, 3]))  # no overflow for absurd values (1e300)
        if not t <= max_translation:
            raise doc.error(key, f"translation |t| = {t:.6g} m is above the physical bound "
                                 f"{max_translation:g} m (a sensor sits on the vehicle; "
                                 "millimetres written as metres?)")
    return m


def check_rigid(doc: YamlDoc, key: str, m: np.ndarray) -> None:
    """Raise at ``key`` unless ``m`` is a rigid transform (within :data:`RIGID_TOL`)."""
    if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
        raise doc.error(key, "last row must be 0 0 0 1, got "
                             + " ".join(repr(x) for x in m[3].tolist()))
    r = m[:3, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > RIGID_TOL:
        raise doc.error(key, f"rotation part is not orthonormal (max |R^T R - I| = {err:.3g}, "
                             f"tolerance {RIGID_TOL:g})")
    det = float(np.linalg.det(r))
    if abs(det - 1.0) > RIGID_TOL:
        raise doc.error(key, f"rotation part has determinant {det:.6g}, expected +1 "
                             "(a reflection is not a rigid transform)")


# ------------------------------------------------------------- sensor files


def read_imu_yaml(path: str | Path) -> tuple[float, ImuNoise, np.ndarray]:
    """EuRoC ``imu0/sensor.yaml``.

    Returns:
        ``(rate_hz, noise, body_T_sensor)``: nominal rate [Hz] in (0,
        :data:`IMU_RATE_MAX_HZ`], continuous-time noise densities / random walks (finite,
        >= 0 and at most :data:`GYRO_NOISE_DENSITY_MAX`, :data:`GYRO_RANDOM_WALK_MAX`,
        :data:`ACCEL_NOISE_DENSITY_MAX`, :data:`ACCEL_RANDOM_WALK_MAX`), and the 4x4 pose
        of the IMU in body (rigid, |t| <= :data:`TBS_TRANSLATION_MAX_M`).
    """
    doc = load_yaml(path)
    choice(doc, "sensor_type", ("imu",), required=False)
    body_T_sensor = transform(doc, "T_BS")
    rate = number(doc, "rate_hz", positive=True, maximum=IMU_RATE_MAX_HZ, unit="Hz")
    noise = ImuNoise(
        gyro_noise_density=number(doc, "gyroscope_noise_density", minimum=0.0,
                                  maximum=GYRO_NOISE_DENSITY_MAX, unit="rad/s/sqrt(Hz)"),
        gyro_random_walk=number(doc, "gyroscope_random_walk", minimum=0.0,
                                maximum=GYRO_RANDOM_WALK_MAX, unit="rad/s^2/sqrt(Hz)"),
        accel_noise_density=number(doc, "accelerometer_noise_density", minimum=0.0,
                                   maximum=ACCEL_NOISE_DENSITY_MAX, unit="m/s^2/sqrt(Hz)"),
        accel_random_walk=number(doc, "accelerometer_random_walk", minimum=0.0,
                                 maximum=ACCEL_RANDOM_WALK_MAX, unit="m/s^3/sqrt(Hz)"),
    )
    return rate, noise, body_T_sensor


def read_camera_yaml(path: str | Path) -> CameraInfo:
    """EuRoC ``cam0/sensor.yaml`` (pinhole + radtan only).

    ``distortion_model`` may be spelled ``radtan`` (Kalibr, vgnav) or
    ``radial-tangential`` (EuRoC); other models (``equidistant``, ...) are refused
    with a message listing what is supported. Bounds: rate in (0,
    :data:`CAMERA_RATE_MAX_HZ`], width and height integers in [1,
    :data:`RESOLUTION_MAX_PX`], focal lengths in (0, :data:`FOCAL_MAX_PX`], principal
    point inside the image (0 < cu <= width, 0 < cv <= height), T_BS as for the IMU.
    """
    doc = load_yaml(path)
    choice(doc, "sensor_type", ("camera",), required=False)
    body_T_cam = transform(doc, "T_BS")
    rate = number(doc, "rate_hz", positive=True, maximum=CAMERA_RATE_MAX_HZ, unit="Hz")
    res = require(doc, "resolution", hint="[width, height] in pixels")
    if (not isinstance(res, (list, tuple)) or len(res) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in res)):
        raise doc.error("resolution", f"expected [width, height] as two positive integers, "
                                      f"got {_describe(res)}")
    if max(res) > RESOLUTION_MAX_PX:
        raise doc.error("resolution", f"{res[0]}x{res[1]} px is above the bound "
                                      f"{RESOLUTION_MAX_PX} px a side")
    w, h = int(res[0]), int(res[1])
    choice(doc, "camera_model", CAMERA_MODELS, known=_UNSUPPORTED_CAMERA)
    fu, fv, cu, cv = number_list(doc, "intrinsics", 4, hint="[fu, fv, cu, cv]")
    if not (fu > 0 and fv > 0):
        raise doc.error("intrinsics", f"focal lengths fu, fv must be > 0, got {fu!r}, {fv!r}")
    if max(fu, fv) > FOCAL_MAX_PX:
        raise doc.error("intrinsics", f"focal lengths fu, fv = {fu!r}, {fv!r} px: above the "
                                      f"physical bound {FOCAL_MAX_PX:g} px")
    if not (0 < cu <= w and 0 < cv <= h):
        raise doc.error("intrinsics", f"principal point (cu, cv) = ({cu!r}, {cv!r}) px must "
                                      f"be > 0 and inside the {w}x{h} image")
    choice(doc, "distortion_model", DISTORTION_MODELS, aliases=DISTORTION_ALIASES,
           known=_UNSUPPORTED_DISTORTION)
    k1, k2, p1, p2 = number_list(doc, "distortion_coefficients", 4, hint="[k1, k2, p1, p2]")
    return CameraInfo(resolution=(w, h), intrinsics=(fu, fv, cu, cv),
                      distortion=(k1, k2, p1, p2), rate_hz=rate, body_T_cam=body_T_cam)


def read_baro_yaml(path: str | Path) -> tuple[float | None, float | None]:
    """Our optional ``baro0/sensor.yaml``: returns ``(rate_hz, noise_std)`` (each may be absent)."""
    doc = load_yaml(path)
    choice(doc, "sensor_type", ("barometer",), required=False)
    rate = number(doc, "rate_hz", required=False, positive=True)
    sigma = number(doc, "noise_std", required=False, minimum=0.0)
    return rate, sigma


def read_flight_yaml(path: str | Path) -> tuple[str | None, GeodeticOrigin | None, dict]:
    """``flight.yaml``: returns ``(name, origin, extra)``; extra = every other key, verbatim."""
    doc = load_yaml(path)
    name = doc.data.get("name")
    if name is not None and (not isinstance(name, str) or not name.strip()):
        raise doc.error("name", f"expected a non-empty string, got {_describe(name)}")
    origin = None
    raw = doc.data.get("origin")
    if raw is not None:
        if not isinstance(raw, dict):
            raise doc.error("origin", f"expected a mapping {{lat, lon, alt}}, got {_describe(raw)}")
        vals = {}
        for k in ("lat", "lon", "alt"):
            if k not in raw:
                raise doc.error("origin", f"missing '{k}' (expected lat [deg], lon [deg], "
                                          "alt [m, WGS84 ellipsoidal])")
            vals[k] = as_float(doc, "origin", raw[k], what=f"a number for '{k}'")
        if not -90.0 <= vals["lat"] <= 90.0:
            raise doc.error("origin", f"lat {vals['lat']!r} is outside [-90, 90] degrees")
        if not -180.0 <= vals["lon"] <= 180.0:
            raise doc.error("origin", f"lon {vals['lon']!r} is outside [-180, 180] degrees")
        origin = GeodeticOrigin(vals["lat"], vals["lon"], vals["alt"])
    extra = {k: v for k, v in doc.data.items() if k not in ("name", "origin")}
    return name, origin, extra


# ------------------------------------------------------------------ writing


def yaml_float(x: float) -> str:
    """A float as YAML 1.1 text that PyYAML reads back as exactly the same float."""
    s = repr(float(x))
    if "e" in s and "." not in s:
        s = s.replace("e", ".0e", 1)
    return s


def _matrix_yaml(key: str, m: np.ndarray, comment: str) -> list[str]:
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{key} must be 4x4, got shape {m.shape}")
    rows = [", ".join(yaml_float(v) for v in r) for r in m.tolist()]
    return [f"# {comment}", f"{key}:", "  cols: 4", "  rows: 4",
            "  data: [" + (",\n         ".join(rows)) + "]"]


def imu_yaml_text(rate_hz: float, noise: ImuNoise, body_T_sensor: np.ndarray) -> str:
    """EuRoC-style ``imu0/sensor.yaml`` text."""
    lines = ["# IMU (EuRoC sensor.yaml keys), written by vgnav", "sensor_type: imu", ""]
    lines += _matrix_yaml("T_BS", body_T_sensor, "Pose of the IMU in the body frame (row-major).")
    lines += [f"rate_hz: {yaml_float(rate_hz)}", "",
              "# Continuous-time noise model.",
              f"gyroscope_noise_density: {yaml_float(noise.gyro_noise_density)}"
              "   # [rad / s / sqrt(Hz)]",
              f"gyroscope_random_walk: {yaml_float(noise.gyro_random_walk)}"
              "   # [rad / s^2 / sqrt(Hz)]",
              f"accelerometer_noise_density: {yaml_float(noise.accel_noise_density)}"
              "   # [m / s^2 / sqrt(Hz)]",
              f"accelerometer_random_walk: {yaml_float(noise.accel_random_walk)}"
              "   # [m / s^3 / sqrt(Hz)]", ""]
    return "\n".join(lines)


def camera_yaml_text(info: CameraInfo) -> str:
    """EuRoC-style ``cam0/sensor.yaml`` text."""
    w, h = (int(v) for v in info.resolution)
    lines = ["# Camera (EuRoC sensor.yaml keys), written by vgnav", "sensor_type: camera", ""]
    lines += _matrix_yaml("T_BS", info.body_T_cam,
                          "Pose of the camera (OpenCV axes) in the body frame (row-major).")
    lines += [f"rate_hz: {yaml_float(info.rate_hz)}",
              f"resolution: [{w}, {h}]   # width, height [px]",
              "camera_model: pinhole",
              "intrinsics: [" + ", ".join(yaml_float(v) for v in info.intrinsics)
              + "]   # fu, fv, cu, cv [px]",
              "distortion_model: radtan",
              "distortion_coefficients: [" + ", ".join(yaml_float(v) for v in info.distortion)
              + "]   # k1, k2, p1, p2", ""]
    return "\n".join(lines)


def baro_yaml_text(rate_hz: float | None, noise_std: float | None) -> str:
    """Our ``baro0/sensor.yaml`` text (absent values are left out)."""
    lines = ["# Barometric altitude sensor, written by vgnav", "sensor_type: barometer"]
    if rate_hz is not None:
        lines.append(f"rate_hz: {yaml_float(rate_hz)}")
    if noise_std is not None:
        lines.append(f"noise_std: {yaml_float(noise_std)}   # white noise std [m]")
    return "\n".join(lines) + "\n"


def flight_yaml_text(name: str, origin: GeodeticOrigin | None, extra: dict) -> str:
    """``flight.yaml`` text: name, origin, then the extra keys verbatim."""
    for k in ("name", "origin"):
        if k in extra:
            raise ValueError(f"Flight.extra must not contain '{k}' (it is a Flight field)")
    doc: dict = {"name": str(name)}
    if origin is not None:
        doc["origin"] = {"lat": float(origin.lat), "lon": float(origin.lon),
                         "alt": float(origin.alt)}
    doc.update(extra)
    head = ("# vgnav flight description. origin: WGS84 lat/lon [deg] and ellipsoidal height [m]\n"
            "# of the ENU world frame.\n")
    try:
        body = yaml.safe_dump(doc, sort_keys=False, default_flow_style=False, allow_unicode=True)
    except yaml.representer.RepresenterError as exc:
        raise ValueError(f"Flight.extra holds a value YAML cannot write: {exc}") from None
    return head + body
