"""Robot cell model: a UR arm holding the build plate under a fixed nozzle (paper §4.1).

Contract: a :class:`Cell` holds everything the planner and the live driver need to know about the
physical set-up — the robot model and its servo rate, the nozzle tip ``p_N`` and axis ``u_N`` in
the robot base frame, the plate-on-flange transform ``T_FW``, joint limits, joint speed and
acceleration limits, feed rates, servoJ settings and the extruder's I/O channels — plus the
planner's own knobs (:class:`PlanOptions`). Inside, lengths are mm and angles radians; the TOML
file (``default_cell.toml`` beside this module documents every key) uses mm and degrees.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path

import numpy as np

from curvelab.errors import InputError

__all__ = [
    "Cell",
    "PlanOptions",
    "ROBOT_MODELS",
    "default_cell",
    "load_cell",
    "cell_from_dict",
    "cell_to_toml",
    "rpy_matrix",
    "DP_BYTES_PER_STATE",
    "dp_memory_mb",
]

ROBOT_MODELS = ("UR5", "UR5e")
HOT_ENDS = ("v6", "cone")  # curvelab.collision.Nozzle() and Nozzle(body=())
# peak memory of the psi/branch search per (keyframe, psi sample) state: IK of 8 branches and
# the transition features (measured with tracemalloc: 2.9 kB)
DP_BYTES_PER_STATE = 3000
_DP_BYTES_PER_TRANSITION = 2300  # one keyframe step: (2 window + 1) x psi samples x 8 x 8
_MAX_SLOWDOWN_PASSES = 1000  # each pass re-samples the whole trajectory


def dp_memory_mb(n_keys: int, planning) -> float:
    """Estimated peak memory (MB) of the psi/branch search over ``n_keys`` keyframes."""
    P = int(planning.psi_samples)
    D = 2 * min(int(planning.psi_window), max(P - 1, 0)) + 1
    return (n_keys * P * DP_BYTES_PER_STATE + D * P * _DP_BYTES_PER_TRANSITION) / 1e6


def _vec(name, value, n):
    a = np.asarray(value, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InputError(f"{name}: expected {n} finite numbers, got {np.asarray(value).tolist()!r}")
    return tuple(float(x) for x in a)


def _positive(name, value):
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{name}: must be > 0, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class PlanOptions:
    """Planner settings (angles in radians).

    psi_min, psi_max : float, rad — sampled range of the free rotation about the nozzle axis.
        A full turn (the default, -180..180 deg) is a circle: psi may wind along the path,
        which is what lets joint 6 unwind; a narrower range is not wrapped.
    psi_samples : int — number of psi samples (>= 1).
    psi_window : int — psi may move at most this many samples between DP keyframes.
    max_keyframes : int — the DP runs on at most this many waypoints (evenly spread).
    wrist_min, elbow_min, shoulder_min : float — hard singularity margins (plan invalid below).
    margin_soft : float — margins below this are penalised ((soft/m - 1)^2).
    singularity_weight : float — rad^2 of joint motion per unit of penalty.
    psi_weight : float — cost per rad^2 of psi change.
    max_slowdown_passes : int — passes of the joint speed/accel slow-down loop (<= 1000).
    max_memory_mb : float, MB — the planner estimates its largest arrays (the psi/branch search:
        ``max_keyframes * psi_samples`` states of ~3 kB; the servo trajectory: ~1.8 kB a sample)
        before allocating them and refuses a plan above this; raise it explicitly for very
        long prints.
    """

    psi_min: float = -np.pi
    psi_max: float = np.pi
    psi_samples: int = 25
    psi_window: int = 2
    max_keyframes: int = 1500
    wrist_min: float = 0.05
    elbow_min: float = 0.05
    shoulder_min: float = 0.02
    margin_soft: float = 0.25
    singularity_weight: float = 1.0
    psi_weight: float = 0.01
    max_slowdown_passes: int = 30
    max_memory_mb: float = 4000.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                raise InputError(f"planning.{f.name}: expected a number, got {v!r}")
            if not np.isfinite(v):
                raise InputError(f"planning.{f.name}: must be finite, got {v!r}")
        for name in ("psi_samples", "psi_window", "max_keyframes", "max_slowdown_passes"):
            v = getattr(self, name)
            if int(v) != v:
                raise InputError(f"planning.{name}: expected a whole number, got {v!r}")
        if not (self.psi_max >= self.psi_min):
            raise InputError(f"planning.psi_max ({self.psi_max}) < psi_min ({self.psi_min})")
        if self.psi_max - self.psi_min > 2 * np.pi + 1e-9:
            raise InputError("planning: psi range wider than 360 deg")
        for name in ("psi_samples", "max_keyframes"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"planning.{name}: must be >= 1, got {getattr(self, name)}")
        if int(self.psi_window) < 0 or int(self.max_slowdown_passes) < 0:
            raise InputError("planning.psi_window / max_slowdown_passes: must be >= 0")
        for name in ("wrist_min", "elbow_min", "shoulder_min"):
            v = getattr(self, name)
            if not (0 <= v < 1):
                raise InputError(f"planning.{name}: must be in [0, 1), got {v}")
        for name in ("margin_soft", "singularity_weight", "psi_weight"):
            if not getattr(self, name) >= 0:
                raise InputError(f"planning.{name}: must be >= 0, got {getattr(self, name)}")
        if int(self.max_slowdown_passes) > _MAX_SLOWDOWN_PASSES:
            raise InputError(
                f"planning.max_slowdown_passes: at most {_MAX_SLOWDOWN_PASSES}, "
                f"got {self.max_slowdown_passes}"
            )
        if not self.max_memory_mb > 0:
            raise InputError(f"planning.max_memory_mb: must be > 0, got {self.max_memory_mb}")
        need = dp_memory_mb(int(self.max_keyframes), self)
        if need > self.max_memory_mb:
            raise InputError(
                f"planning.psi_samples = {self.psi_samples} (psi_window {self.psi_window}) x "
                f"max_keyframes = {self.max_keyframes} needs up to ~{need:.0f} MB for the "
                f"psi/branch search, over planning.max_memory_mb = {self.max_memory_mb:g}; "
                "lower them (or raise max_memory_mb)"
            )


@dataclass(frozen=True, kw_only=True)
class Cell:
    """A UR robot cell (see ``default_cell.toml`` for every key with its default).

    Attributes (internal units: mm, rad, s)
    ----------
    robot : str — "UR5" or "UR5e".
    servo_rate : float, Hz — servoJ stream rate (125 CB3, 500 e-Series).
    nozzle_tip : (3,) mm — p_N in the base frame.
    nozzle_axis : (3,) unit — u_N, from the tip into the nozzle, base frame.
    plate_translation : (3,) mm, plate_rpy : (3,) rad — T_FW (plate frame in the flange frame).
    joint_min, joint_max : (6,) rad; joint_speed : (6,) rad/s; joint_accel : (6,) rad/s^2.
    feed_rate, travel_rate : mm/s; path_accel : mm/s^2; junction_deviation : mm;
    rotation_radius : mm per rad; move_speed : rad/s; move_accel : rad/s^2.
    lookahead_time : s; gain : servoJ gain.
    extruder_digital_out, extruder_analog_out : int — standard I/O channels;
    extruder_full_scale : mm/s of filament at analog 1.0; extruder_rate_step : analog resolution.
    link_radius : (8,) mm — collision capsules of base, shoulder, upper arm, elbow, forearm,
        wrist 1, 2, 3 (:mod:`curvelab.machine.clearance`);
    upper_arm_offset, forearm_offset : mm — the upper arm and forearm tubes from the DH line,
        along the shoulder axis.
    plate_size : (2,) mm (x, y, centred on the plate frame); plate_thickness : mm below the
        plate's top face.
    hot_end : "v6" or "cone" — the :class:`~curvelab.collision.Nozzle` fixed at the tip;
    body_radius, body_height : mm — the extruder body above the hot end (a cylinder), the top
        stage of the cell's nozzle (:func:`curvelab.machine.clearance.hot_end`; the defaults
        are ``Nozzle()``'s);
    table_z : mm — the table the robot stands on (base frame);
    clearance : mm — the least distance a moving body keeps from an obstacle;
    sweep_step : mm — motion bound between checked samples (see ``clearance``).
    planning : PlanOptions.
    """

    robot: str = "UR5"
    servo_rate: float = 125.0
    nozzle_tip: tuple = (-450.0, -200.0, 420.0)
    nozzle_axis: tuple = (0.0, 0.0, 1.0)
    plate_translation: tuple = (0.0, 0.0, 40.0)
    plate_rpy: tuple = (0.0, 0.0, 0.0)
    joint_min: tuple = (-2 * np.pi,) * 6
    joint_max: tuple = (2 * np.pi,) * 6
    joint_speed: tuple = tuple(np.radians([60.0, 60.0, 60.0, 90.0, 90.0, 90.0]))
    joint_accel: tuple = tuple(np.radians([240.0, 240.0, 240.0, 360.0, 360.0, 360.0]))
    feed_rate: float = 20.0
    travel_rate: float = 50.0
    path_accel: float = 200.0
    junction_deviation: float = 0.05
    rotation_radius: float = 10.0
    move_speed: float = float(np.radians(30.0))
    move_accel: float = float(np.radians(60.0))
    lookahead_time: float = 0.1
    gain: float = 300.0
    extruder_digital_out: int = 0
    extruder_analog_out: int = 0
    extruder_full_scale: float = 10.0
    extruder_rate_step: float = 0.01
    link_radius: tuple = (75.0, 60.0, 55.0, 50.0, 45.0, 45.0, 45.0, 45.0)
    upper_arm_offset: float = 135.85
    forearm_offset: float = 16.15
    plate_size: tuple = (150.0, 150.0)
    plate_thickness: float = 8.0
    hot_end: str = "v6"
    body_radius: float = 35.0
    body_height: float = 120.0
    table_z: float = 0.0
    clearance: float = 5.0
    sweep_step: float = 2.0
    planning: PlanOptions = field(default_factory=PlanOptions)

    def __post_init__(self):
        for f in fields(self):  # a quoted number in the file is a string: say so, by key
            v = getattr(self, f.name)
            if f.type in (float, int, "float", "int") and (
                isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating)
            ):
                raise InputError(f"{f.name}: expected a number, got {v!r}")
        if self.robot not in ROBOT_MODELS:
            raise InputError(f"robot.model: expected one of {ROBOT_MODELS}, got {self.robot!r}")
        set_ = object.__setattr__
        for name, n in (
            ("nozzle_tip", 3),
            ("nozzle_axis", 3),
            ("plate_translation", 3),
            ("plate_rpy", 3),
            ("joint_min", 6),
            ("joint_max", 6),
            ("joint_speed", 6),
            ("joint_accel", 6),
            ("link_radius", 8),
            ("plate_size", 2),
        ):
            set_(self, name, _vec(name, getattr(self, name), n))
        axis = np.asarray(self.nozzle_axis)
        if not np.linalg.norm(axis) > 1e-9:
            raise InputError("nozzle.axis: zero vector")
        set_(self, "nozzle_axis", tuple(axis / np.linalg.norm(axis)))
        lo, hi = np.asarray(self.joint_min), np.asarray(self.joint_max)
        if np.any(hi <= lo):
            raise InputError(f"limits: joint_max <= joint_min for {int(np.sum(hi <= lo))} joints")
        if np.any(np.asarray(self.joint_speed) <= 0) or np.any(np.asarray(self.joint_accel) <= 0):
            raise InputError("limits: joint_speed and joint_accel must be > 0")
        for name in (
            "servo_rate",
            "feed_rate",
            "travel_rate",
            "path_accel",
            "junction_deviation",
            "rotation_radius",
            "move_speed",
            "move_accel",
            "extruder_full_scale",
            "extruder_rate_step",
            "plate_thickness",
            "body_radius",
            "body_height",
            "sweep_step",
        ):
            _positive(name, getattr(self, name))
        if np.any(np.asarray(self.link_radius) <= 0) or np.any(np.asarray(self.plate_size) <= 0):
            raise InputError("links.radius and plate.size: every value must be > 0 mm")
        for name in ("upper_arm_offset", "forearm_offset", "table_z", "clearance"):
            if not np.isfinite(getattr(self, name)):
                raise InputError(f"{name}: must be finite, got {getattr(self, name)!r}")
        if self.clearance < 0:
            raise InputError(f"obstacles.clearance: must be >= 0 mm, got {self.clearance}")
        if self.hot_end not in HOT_ENDS:
            raise InputError(f"obstacles.hot_end: expected one of {HOT_ENDS}, got {self.hot_end!r}")
        if not (0.03 <= self.lookahead_time <= 0.2):
            raise InputError(
                f"servo.lookahead_time: must be in [0.03, 0.2] s, got {self.lookahead_time}"
            )
        if not (100 <= self.gain <= 2000):
            raise InputError(f"servo.gain: must be in [100, 2000], got {self.gain}")
        for name in ("extruder_digital_out", "extruder_analog_out"):
            v = getattr(self, name)
            if int(v) != v or not (0 <= v <= 7):
                raise InputError(f"extruder.{name.removeprefix('extruder_')}: 0..7, got {v}")
        if self.extruder_analog_out > 1:
            raise InputError(f"extruder.analog_out: 0 or 1, got {self.extruder_analog_out}")

    @property
    def T_FW(self) -> np.ndarray:
        """(4,4) plate frame W in the flange frame F (mm)."""
        T = np.eye(4)
        T[:3, :3] = rpy_matrix(self.plate_rpy)
        T[:3, 3] = self.plate_translation
        return T

    @property
    def p_N(self) -> np.ndarray:
        return np.asarray(self.nozzle_tip, dtype=float)

    @property
    def u_N(self) -> np.ndarray:
        return np.asarray(self.nozzle_axis, dtype=float)

    @property
    def q_min(self) -> np.ndarray:
        return np.asarray(self.joint_min)

    @property
    def q_max(self) -> np.ndarray:
        return np.asarray(self.joint_max)

    @property
    def qd_max(self) -> np.ndarray:
        return np.asarray(self.joint_speed)

    @property
    def qdd_max(self) -> np.ndarray:
        return np.asarray(self.joint_accel)


def rpy_matrix(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for ``rpy = (roll, pitch, yaw)`` in radians, (3,3)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


# TOML key -> (Cell field, converter to internal units, converter back to file units)
_deg = (np.radians, np.degrees)
_one = (lambda x: x, lambda x: x)
_SCHEMA = {
    "robot": {"model": ("robot", _one), "servo_rate": ("servo_rate", _one)},
    "nozzle": {"tip": ("nozzle_tip", _one), "axis": ("nozzle_axis", _one)},
    "plate": {
        "translation": ("plate_translation", _one),
        "rpy": ("plate_rpy", _deg),
        "size": ("plate_size", _one),
        "thickness": ("plate_thickness", _one),
    },
    "limits": {
        "joint_min": ("joint_min", _deg),
        "joint_max": ("joint_max", _deg),
        "joint_speed": ("joint_speed", _deg),
        "joint_accel": ("joint_accel", _deg),
    },
    "motion": {
        "feed_rate": ("feed_rate", _one),
        "travel_rate": ("travel_rate", _one),
        "path_accel": ("path_accel", _one),
        "junction_deviation": ("junction_deviation", _one),
        "rotation_radius": ("rotation_radius", _one),
        "move_speed": ("move_speed", _deg),
        "move_accel": ("move_accel", _deg),
    },
    "servo": {"lookahead_time": ("lookahead_time", _one), "gain": ("gain", _one)},
    "extruder": {
        "digital_out": ("extruder_digital_out", _one),
        "analog_out": ("extruder_analog_out", _one),
        "full_scale": ("extruder_full_scale", _one),
        "rate_step": ("extruder_rate_step", _one),
    },
    "links": {
        "radius": ("link_radius", _one),
        "upper_arm_offset": ("upper_arm_offset", _one),
        "forearm_offset": ("forearm_offset", _one),
    },
    "obstacles": {
        "hot_end": ("hot_end", _one),
        "body_radius": ("body_radius", _one),
        "body_height": ("body_height", _one),
        "table_z": ("table_z", _one),
        "clearance": ("clearance", _one),
        "sweep_step": ("sweep_step", _one),
    },
}
_PLANNING_DEG = {"psi_min", "psi_max"}


def _convert(value, conv):
    if isinstance(value, str):
        return value
    items = value if isinstance(value, list) else [value]
    if any(isinstance(x, bool) for x in items):
        raise TypeError("true/false is not a number")
    out = conv(np.asarray(value, dtype=float))
    return tuple(float(x) for x in out) if out.ndim else float(out)


def cell_from_dict(d: dict, source: str | None = None) -> Cell:
    """Build a :class:`Cell` from a parsed TOML table (file units: mm, degrees).

    Unknown sections or keys are errors (a typo must not silently fall back to a default).
    """
    kw = {}
    for section, table in d.items():
        if section == "planning":
            continue
        if section not in _SCHEMA or not isinstance(table, dict):
            raise InputError(f"unknown section [{section}]", source)
        for key, value in table.items():
            if key not in _SCHEMA[section]:
                raise InputError(f"unknown key {section}.{key}", source)
            name, (to_internal, _) = _SCHEMA[section][key]
            try:
                kw[name] = _convert(value, to_internal)
            except (TypeError, ValueError) as exc:
                raise InputError(f"{section}.{key}: not a number or list ({exc})", source) from None
    plan_kw = {}
    names = {f.name for f in fields(PlanOptions)}
    for key, value in d.get("planning", {}).items():
        if key not in names:
            raise InputError(f"unknown key planning.{key}", source)
        if key in _PLANNING_DEG:
            try:
                value = float(np.radians(value))
            except (TypeError, ValueError):
                raise InputError(f"planning.{key}: not a number ({value!r})", source) from None
        plan_kw[key] = value
    for key in ("extruder_digital_out", "extruder_analog_out"):
        if key in kw:
            kw[key] = int(kw[key])
    try:
        return Cell(**kw, planning=PlanOptions(**plan_kw))
    except InputError as exc:
        if source:
            raise InputError(exc.detail, source) from None
        raise


def load_cell(path=None) -> Cell:
    """Read a cell TOML file; ``None`` gives the packaged default (``default_cell.toml``)."""
    if path is None:
        text = resources.files("curvelab.machine").joinpath("default_cell.toml").read_text()
        source = "default_cell.toml"
    else:
        path = Path(path)
        if not path.is_file():
            raise InputError("cell file not found", str(path))
        source = str(path)
        try:
            text = path.read_bytes().decode("utf-8")
        except UnicodeDecodeError:
            raise InputError("not a TOML text file (not UTF-8)", source) from None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML ({exc})", source) from None
    return cell_from_dict(d, source)


def default_cell() -> Cell:
    """The packaged default cell (UR5 CB3, see ``default_cell.toml``)."""
    return load_cell(None)


def _fmt(v):
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_fmt(float(x)) for x in v) + "]"
    return repr(float(v))


def cell_to_toml(cell: Cell) -> str:
    """The cell as TOML text in file units; ``cell_from_dict(tomllib.loads(text))`` round-trips."""
    lines = ["# curvelab robot cell (mm, degrees, seconds)"]
    for section, table in _SCHEMA.items():
        lines.append(f"\n[{section}]")
        for key, (name, (_, to_file)) in table.items():
            value = getattr(cell, name)
            if not isinstance(value, str):
                value = _convert(value, to_file)
                if name.startswith("extruder_") and name.endswith("_out"):
                    value = int(value)
            lines.append(f"{key} = {_fmt(value)}")
    lines.append("\n[planning]")
    for f in fields(PlanOptions):
        value = getattr(cell.planning, f.name)
        if f.name in _PLANNING_DEG:
            value = float(np.degrees(value))
        lines.append(f"{f.name} = {_fmt(value)}")
    return "\n".join(lines) + "\n"
