"""Machine profiles for the table–table 5-axis G-code writer (TOML files).

Contract: a :class:`MachineProfile` holds what :func:`curvelab.machine.program.write_program`
needs beyond the toolpath — the machine's kinematics and soft limits (a
:class:`~curvelab.machine.gcode.TableTable`), output units, feeds, temperatures, prime and
retract lengths, how C is unwound, and the start and end code. ``profiles/table_table.toml``
beside this module is the one home of the defaults and documents every key; a user's file
overrides any of them and may not add others.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from curvelab.errors import InputError
from curvelab.machine.gcode import TableTable

__all__ = [
    "MachineProfile",
    "UNWIND_MODES",
    "UNITS",
    "default_profile",
    "load_profile",
    "profile_from_dict",
]

UNWIND_MODES = ("none", "rotate", "reset")
UNITS = ("mm", "inch")
MAX_PROFILE_BYTES = 1 << 20  # a profile is a few kB; anything larger is not one
DEFAULT_FILE = "table_table.toml"
_PLACEHOLDERS = ("nozzle", "bed", "prime", "retract")
_LIMIT_KEYS = ("x", "y", "z", "tilt", "rotation")


@dataclass(frozen=True, kw_only=True)
class MachineProfile:
    """A table–table printer as the G-code writer sees it (see ``profiles/table_table.toml``).

    Attributes
    ----------
    name : str
    machine : TableTable — axes, rotation centre (mm), soft limits (mm, deg), singular cone
        (deg), feed mode, rotary feed (deg/min), E mode, written digits
    units : str — "mm" (G21) or "inch" (G20)
    print_feed, travel_feed : float, mm/min — tip speed over the part
    nozzle_temp, bed_temp : float, degrees Celsius
    prime_mm, retract_mm : float, mm of filament
    approach_mm : float, mm — the first point is reached and the last left along the nozzle
        axis from this far
    c_unwind : str — "rotate", "reset" or "none"
    c_unwind_turns : float — unwind at a travel once |C| is beyond this many turns
    start_code, end_code : str — templates with ``{nozzle} {bed} {prime} {retract}``
    """

    name: str
    machine: TableTable
    units: str
    print_feed: float
    travel_feed: float
    nozzle_temp: float
    bed_temp: float
    prime_mm: float
    retract_mm: float
    approach_mm: float
    c_unwind: str
    c_unwind_turns: float
    start_code: str
    end_code: str

    def __post_init__(self):
        if self.units not in UNITS:
            raise InputError(
                f"machine.units: expected one of {', '.join(UNITS)}, got {self.units!r}"
            )
        if self.c_unwind not in UNWIND_MODES:
            raise InputError(
                f"rotary.unwind: expected one of {', '.join(UNWIND_MODES)}, got {self.c_unwind!r}"
            )
        for name, v, lo, hi in (
            ("feeds.print", self.print_feed, 1e-3, 1e6),
            ("feeds.travel", self.travel_feed, 1e-3, 1e6),
            ("temperatures.nozzle", self.nozzle_temp, 0.0, 500.0),
            ("temperatures.bed", self.bed_temp, 0.0, 200.0),
            ("extruder.prime", self.prime_mm, 0.0, 100.0),
            ("extruder.retract", self.retract_mm, 0.0, 100.0),
            ("moves.approach", self.approach_mm, 0.0, 500.0),
            ("rotary.unwind_turns", self.c_unwind_turns, 0.5, 1e4),
        ):
            if not lo <= v <= hi:
                raise InputError(f"{name}: must be in [{lo:g}, {hi:g}], got {v!r}")
        for name, text in (("gcode.start", self.start_code), ("gcode.end", self.end_code)):
            unknown = sorted(set(re.findall(r"\{(\w*)\}", text)) - set(_PLACEHOLDERS))
            if unknown:
                raise InputError(
                    f"{name}: unknown placeholder {{{unknown[0]}}} "
                    f"(known: {', '.join(_PLACEHOLDERS)})"
                )
        ends = re.findall(r"^\s*M(?:2|30)\b", _strip_comments(self.end_code), re.I | re.M)
        if not ends:
            raise InputError("gcode.end: must end the program with M2 or M30")

    def _fill(self, text: str) -> list[str]:
        values = {
            "nozzle": f"{self.nozzle_temp:g}",
            "bed": f"{self.bed_temp:g}",
            "prime": f"{self.prime_mm:g}",
            "retract": f"{self.retract_mm:g}",
        }
        filled = re.sub(r"\{(\w+)\}", lambda m: values[m.group(1)], text)
        return [line.rstrip() for line in filled.strip().splitlines()]

    def start_lines(self) -> list[str]:
        """The start code with its placeholders filled in, one string per line."""
        return self._fill(self.start_code)

    def end_lines(self) -> list[str]:
        """The end code with its placeholders filled in, one string per line."""
        return self._fill(self.end_code)


def _strip_comments(text: str) -> str:
    return "\n".join(re.sub(r"\(.*?\)", "", line.split(";", 1)[0]) for line in text.splitlines())


def _default_dict() -> dict:
    return tomllib.loads(
        resources.files("curvelab.machine").joinpath("profiles", DEFAULT_FILE).read_text()
    )


def _merge(default: dict, user: dict, source: str) -> dict:
    """``default`` overlaid with ``user``; unknown sections and keys, and values of the wrong
    type, raise :class:`InputError` naming them."""
    out = {}
    for section, keys in user.items():
        if section not in default:
            raise InputError(f"unknown section [{section}] (known: {', '.join(default)})", source)
        if not isinstance(keys, dict):
            raise InputError(f"[{section}] must be a table of keys", source)
        for key, value in keys.items():
            if key not in default[section]:
                raise InputError(
                    f"unknown key {key!r} in [{section}] (known: {', '.join(default[section])})",
                    source,
                )
            ref = default[section][key]
            if isinstance(ref, bool) or isinstance(ref, str):
                ok = type(value) is type(ref)
            elif isinstance(ref, float):
                ok = isinstance(value, int | float) and not isinstance(value, bool)
            elif isinstance(ref, list):
                ok = (
                    isinstance(value, list)
                    and len(value) == len(ref)
                    and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
                )
            else:
                ok = isinstance(value, int) and not isinstance(value, bool)
            if not ok:
                raise InputError(
                    f"[{section}] {key}: expected {_describe(ref)}, got {value!r}", source
                )
    for section, keys in default.items():
        out[section] = {**keys, **user.get(section, {})}
    return out


def _describe(ref) -> str:
    if isinstance(ref, list):
        return f"a list of {len(ref)} numbers"
    return {bool: "true or false", str: "a string", float: "a number", int: "an integer"}[type(ref)]


def profile_from_dict(data: dict, source: str = "profile") -> MachineProfile:
    """A :class:`MachineProfile` from a parsed TOML table (missing keys take the defaults of
    ``profiles/table_table.toml``)."""
    d = _merge(_default_dict(), data, source)
    m, k, lim, rot = d["machine"], d["kinematics"], d["limits"], d["rotary"]
    try:
        machine = TableTable(
            axes=tuple(m["axes"].upper()),
            extruder=m["extruder"].upper(),
            rotation_centre=tuple(float(v) for v in k["rotation_centre"]),
            limits=tuple((float(lim[a][0]), float(lim[a][1])) for a in _LIMIT_KEYS),
            singular_deg=float(k["singular_deg"]),
            feed_mode=m["feed_mode"],
            rotary_feed=float(rot["feed"]),
            relative_e=m["relative_e"],
            decimals=m["decimals"],
            angle_decimals=m["angle_decimals"],
        )
        return MachineProfile(
            name=m["name"],
            machine=machine,
            units=m["units"],
            print_feed=float(d["feeds"]["print"]),
            travel_feed=float(d["feeds"]["travel"]),
            nozzle_temp=float(d["temperatures"]["nozzle"]),
            bed_temp=float(d["temperatures"]["bed"]),
            prime_mm=float(d["extruder"]["prime"]),
            retract_mm=float(d["extruder"]["retract"]),
            approach_mm=float(d["moves"]["approach"]),
            c_unwind=rot["unwind"],
            c_unwind_turns=float(rot["unwind_turns"]),
            start_code=d["gcode"]["start"],
            end_code=d["gcode"]["end"],
        )
    except InputError as exc:
        raise InputError(exc.detail, source) from None


def default_profile() -> MachineProfile:
    """The documented default profile, ``profiles/table_table.toml``."""
    return profile_from_dict({}, DEFAULT_FILE)


def load_profile(path=None) -> MachineProfile:
    """Read a machine profile (TOML); ``None`` gives :func:`default_profile`.

    Raises
    ------
    InputError
        missing, oversized or unreadable file, unknown section or key, wrong type, value out
        of range; the message starts with the file name.
    """
    if path is None:
        return default_profile()
    p = Path(path)
    if not p.is_file():
        raise InputError("no such profile file", str(p))
    size = p.stat().st_size
    if size > MAX_PROFILE_BYTES:
        raise InputError(f"{size} bytes; a profile is at most {MAX_PROFILE_BYTES} bytes", str(p))
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not TOML ({str(exc).splitlines()[0]})", str(p)) from None
    return profile_from_dict(data, str(p))
