"""Scenes for the MuJoCo world: the ground (plane or bumps, raised blocks) and loose objects.

A scene is data: a TOML file (``version = 1``) read by :func:`load_scene`, or built from
values. ``morphogear sim --scene NAME|FILE`` loads one (NAME: a scene shipped in
``mav_sim_stub/physics/scenes/``, :func:`shipped_scenes`), ``--object`` adds objects to it.

File layout (every key checked, units in the names; an error names the file and the key)::

    version = 1
    name = "pick and place"            # optional
    description = "..."                # optional

    [terrain]                          # optional: a flat plane of friction 0.8
    kind = "plane"                     # "plane" or "bumps" (bump_height_m, bump_radius_m,
    friction = 0.8                     #  bump_count, clear_radius_m, size_m, seed)

    [[block]]                          # raised ground: a step or a ramp (repeatable)
    name = "step"
    north_m = 5.0                      # centre of its top face (m, NED, from the start)
    east_m = 0.5
    length_m = 4.0                     # along yaw_deg (0: north)
    width_m = 1.0                      # across
    height_m = 0.10                    # top face above the ground plane
    slope_deg = 0.0                    # optional: top tilted about the length axis, rising right
    yaw_deg = 0.0                      # optional

    [[object]]                         # a loose rigid object (repeatable)
    name = "box"
    kind = "box"                       # box: size_m = [x, y, z]; bar: length_m, width_m (square
    size_m = [0.05, 0.05, 0.05]        #  section, lying along yaw); cylinder: diameter_m,
    mass_kg = 0.3                      #  height_m (upright)
    friction = 0.8                     # its surface's sliding friction, against fingers and ground
    north_m = 0.55                     # centre (m, NED, from the start)
    east_m = 0.55
    yaw_deg = 45.0                     # optional
    lift_m = 0.0                       # optional: its bottom this far above the ground under it

An object rests on the ground under its centre (blocks included) unless ``lift_m`` raises it.
Objects collide with the ground, the blocks, the robot (its feet, legs, frame), each other and
the gripper fingers (the only thing the fingers touch).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from foundation.errors import MorphoGearError

from .terrain import Block, Terrain

OBJECT_KINDS = ("box", "bar", "cylinder")
MAX_OBJECT_SIZE_M = 2.0
MAX_OBJECT_MASS_KG = 20.0
MAX_SCENE_DISTANCE_M = 50.0


class SceneError(MorphoGearError, ValueError):
    """A scene file or option that cannot be used; names the file (or option) and the key."""

    def __init__(self, where: str, key: str | None, reason: str):
        self.where, self.key, self.reason = where, key, reason
        super().__init__(f"{where}: {key}: {reason}" if key else f"{where}: {reason}")


@dataclass(frozen=True)
class SceneObject:
    """A loose rigid object. Sizes are full lengths (m); the pose is its centre (NED, m) and yaw.

    ``half_extents_m`` are MuJoCo's box half sizes (for a cylinder: radius, radius, half height);
    ``lift_m`` is its bottom's height above the ground under its centre.

    Raises (on construction):
        ValueError: an unknown kind, a size, mass or friction out of range, a non-finite pose.
    """

    name: str
    kind: str
    size_m: tuple[float, float, float]   # box: x, y, z; bar: length, width, width; cylinder: d, d, height
    mass_kg: float
    friction: float
    north_m: float
    east_m: float
    yaw_rad: float = 0.0
    lift_m: float = 0.0

    def __post_init__(self):
        if self.kind not in OBJECT_KINDS:
            raise ValueError(f"object {self.name!r}: kind {self.kind!r} is not one of {', '.join(OBJECT_KINDS)}")
        if len(self.size_m) != 3 or not all(math.isfinite(v) and 0.005 <= v <= MAX_OBJECT_SIZE_M for v in self.size_m):
            raise ValueError(f"object {self.name!r}: sizes {self.size_m} m must be in [0.005, {MAX_OBJECT_SIZE_M}]")
        if not (math.isfinite(self.mass_kg) and 0.001 <= self.mass_kg <= MAX_OBJECT_MASS_KG):
            raise ValueError(f"object {self.name!r}: mass {self.mass_kg!r} kg must be in [0.001, {MAX_OBJECT_MASS_KG}]")
        if not (math.isfinite(self.friction) and 0.05 <= self.friction <= 2.0):
            raise ValueError(f"object {self.name!r}: friction {self.friction!r} must be in [0.05, 2]")
        for k in ("north_m", "east_m", "yaw_rad"):
            if not math.isfinite(getattr(self, k)):
                raise ValueError(f"object {self.name!r}: {k} must be finite")
        if not (math.isfinite(self.lift_m) and 0.0 <= self.lift_m <= 5.0):
            raise ValueError(f"object {self.name!r}: lift {self.lift_m!r} m must be in [0, 5]")

    @property
    def half_extents_m(self) -> tuple[float, float, float]:
        return tuple(0.5 * v for v in self.size_m)

    @property
    def height_m(self) -> float:
        return self.size_m[2]

    @property
    def width_m(self) -> float:
        """Its extent across its yaw axis (what a gripper closing across it spans)."""
        return self.size_m[1]


@dataclass(frozen=True)
class Scene:
    """What the world holds besides the robot: the ground and the objects.

    Raises (on construction):
        ValueError: two objects with one name.
    """

    name: str = "empty"
    terrain: Terrain = field(default_factory=Terrain)
    objects: tuple[SceneObject, ...] = ()
    description: str = ""
    source: str = ""            # the file it came from ("" when built in code)

    def __post_init__(self):
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"object names must be distinct, got {names}")

    def with_objects(self, *objects: SceneObject) -> Scene:
        """This scene with more objects (e.g. ``morphogear sim --object``)."""
        return replace(self, objects=self.objects + tuple(objects))

    def object(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)


# ---------------------------------------------------------------------------------------------
# Loading


def _num(where: str, key: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise SceneError(where, key, f"expected a number in [{lo:g}, {hi:g}], got {value!r}")
    if not lo <= value <= hi:
        raise SceneError(where, key, f"{value!r} is outside [{lo:g}, {hi:g}]")
    return float(value)


def _table(where: str, key: str, raw: Any, allowed: dict[str, tuple[float, float] | type | None],
           required: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise SceneError(where, key, f"expected a table, got {type(raw).__name__}")
    out: dict[str, Any] = {}
    for k, v in raw.items():
        full = f"{key}.{k}"
        if k not in allowed:
            raise SceneError(where, full, f"unknown key (allowed: {', '.join(allowed)})")
        spec = allowed[k]
        if spec is str:
            if not isinstance(v, str) or not v:
                raise SceneError(where, full, f"expected a non-empty string, got {v!r}")
            out[k] = v
        elif spec is list:
            if not isinstance(v, list) or len(v) != 3:
                raise SceneError(where, full, f"expected [x, y, z] in m, got {v!r}")
            out[k] = tuple(_num(where, f"{full}[{i}]", c, 0.005, MAX_OBJECT_SIZE_M) for i, c in enumerate(v))
        else:
            out[k] = _num(where, full, v, *spec)
    for k in required:
        if k not in raw:
            raise SceneError(where, f"{key}.{k}", "missing key")
    return out


_D = MAX_SCENE_DISTANCE_M
_TERRAIN_KEYS = {"kind": str, "friction": (0.05, 2.0), "size_m": (0.5, 50.0), "bump_height_m": (0.0, 0.5),
                 "bump_radius_m": (0.01, 2.0), "bump_count": (0, 1000), "clear_radius_m": (0.0, 10.0),
                 "resolution_m": (0.005, 0.5), "seed": (0, 2 ** 31 - 1)}
_BLOCK_KEYS = {"name": str, "north_m": (-_D, _D), "east_m": (-_D, _D), "length_m": (0.01, 2 * _D),
               "width_m": (0.01, 2 * _D), "height_m": (0.001, 2.0), "slope_deg": (-40.0, 40.0),
               "yaw_deg": (-360.0, 360.0)}
_OBJECT_COMMON = {"name": str, "kind": str, "mass_kg": (0.001, MAX_OBJECT_MASS_KG), "friction": (0.05, 2.0),
                  "north_m": (-_D, _D), "east_m": (-_D, _D), "yaw_deg": (-360.0, 360.0), "lift_m": (0.0, 5.0)}
_OBJECT_SIZE = {"box": {"size_m": list},
                "bar": {"length_m": (0.005, MAX_OBJECT_SIZE_M), "width_m": (0.005, MAX_OBJECT_SIZE_M)},
                "cylinder": {"diameter_m": (0.005, MAX_OBJECT_SIZE_M), "height_m": (0.005, MAX_OBJECT_SIZE_M)}}


def object_from_table(where: str, key: str, raw: Any) -> SceneObject:
    """One ``[[object]]`` table (or an ``--object`` option's keys) as a :class:`SceneObject`.

    Raises:
        SceneError: naming ``where`` and the key.
    """
    if not isinstance(raw, dict):
        raise SceneError(where, key, f"expected a table, got {type(raw).__name__}")
    kind = raw.get("kind")
    if kind not in OBJECT_KINDS:
        raise SceneError(where, f"{key}.kind", f"{kind!r} is not one of {', '.join(OBJECT_KINDS)}")
    sizes = _OBJECT_SIZE[kind]
    v = _table(where, key, raw, {**_OBJECT_COMMON, **sizes},
               ("name", "kind", "mass_kg", "friction", "north_m", "east_m", *sizes))
    if kind == "box":
        size = v["size_m"]
    elif kind == "bar":
        size = (v["length_m"], v["width_m"], v["width_m"])
    else:
        size = (v["diameter_m"], v["diameter_m"], v["height_m"])
    try:
        return SceneObject(name=v["name"], kind=kind, size_m=size, mass_kg=v["mass_kg"], friction=v["friction"],
                           north_m=v["north_m"], east_m=v["east_m"], yaw_rad=math.radians(v.get("yaw_deg", 0.0)),
                           lift_m=v.get("lift_m", 0.0))
    except ValueError as exc:
        raise SceneError(where, key, str(exc)) from None


def scene_from_data(data: dict[str, Any], where: str) -> Scene:
    """A scene from parsed TOML data (see the module doc). Raises SceneError naming ``where``."""
    for k in data:
        if k not in ("version", "name", "description", "terrain", "block", "object"):
            raise SceneError(where, k, "unknown key (allowed: version, name, description, terrain, block, object)")
    if data.get("version") != 1:
        raise SceneError(where, "version", f"must be 1, got {data.get('version')!r}")
    for k in ("name", "description"):
        if k in data and not isinstance(data[k], str):
            raise SceneError(where, k, f"expected a string, got {data[k]!r}")
    blocks = []
    for i, raw in enumerate(_list(where, "block", data.get("block", []))):
        key = f"block[{i}]"
        v = _table(where, key, raw, _BLOCK_KEYS, ("name", "north_m", "east_m", "length_m", "width_m", "height_m"))
        try:
            blocks.append(Block(v["name"], v["north_m"], v["east_m"], v["length_m"], v["width_m"], v["height_m"],
                                math.radians(v.get("slope_deg", 0.0)), math.radians(v.get("yaw_deg", 0.0))))
        except ValueError as exc:
            raise SceneError(where, key, str(exc)) from None
    t = _table(where, "terrain", data.get("terrain", {}), _TERRAIN_KEYS, ())
    for k in ("bump_count", "seed"):
        if k in t:
            if not float(t[k]).is_integer():
                raise SceneError(where, f"terrain.{k}", f"expected a whole number, got {t[k]!r}")
            t[k] = int(t[k])
    try:
        terrain = Terrain(**t, blocks=tuple(blocks))
    except (TypeError, ValueError) as exc:
        raise SceneError(where, "terrain", str(exc)) from None
    objects = [object_from_table(where, f"object[{i}]", raw)
               for i, raw in enumerate(_list(where, "object", data.get("object", [])))]
    try:
        return Scene(name=data.get("name", Path(where).stem), terrain=terrain, objects=tuple(objects),
                     description=data.get("description", ""), source=where)
    except ValueError as exc:
        raise SceneError(where, "object", str(exc)) from None


def _list(where: str, key: str, raw: Any) -> list:
    if not isinstance(raw, list):
        raise SceneError(where, key, f"expected [[{key}]] tables, got {type(raw).__name__}")
    return raw


def load_scene(path_or_name: str | Path) -> Scene:
    """A scene file, or a shipped scene by name (``pick_and_place``, ``step``, ...).

    Raises:
        SceneError: the file is missing or not valid TOML, or a key is wrong (file and key named).
    """
    p = Path(path_or_name)
    if not p.suffix and not p.exists():
        shipped = shipped_scenes()
        if str(path_or_name) not in shipped:
            raise SceneError(str(path_or_name), None,
                             f"no such scene file, nor a shipped scene ({', '.join(sorted(shipped))})")
        p = shipped[str(path_or_name)]
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SceneError(str(p), None, exc.strerror or str(exc)) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(str(p), None, f"not valid TOML: {exc}") from None
    return scene_from_data(data, str(p))


def shipped_scenes() -> dict[str, Path]:
    """The scenes shipped with the package: name -> file."""
    folder = resources.files("mav_sim_stub.physics") / "scenes"
    return {Path(str(f)).stem: Path(str(f)) for f in folder.iterdir() if str(f).endswith(".toml")}


def parse_object_option(text: str, index: int) -> SceneObject:
    """``--object kind=box,size_m=0.05x0.05x0.05,mass_kg=0.3,friction=0.8,north_m=0.5,east_m=0.5``:
    the same keys as an ``[[object]]`` table, ``name`` defaulting to ``object<index>``.

    Raises:
        SceneError: a malformed item or a wrong key or value, naming the option.
    """
    where = f"--object {text}"
    raw: dict[str, Any] = {"name": f"object{index}"}
    for item in text.split(","):
        k, sep, v = item.partition("=")
        k = k.strip()
        if not sep or not k:
            raise SceneError(where, None, f"expected KEY=VALUE items separated by commas, got {item!r}")
        if k in ("name", "kind"):
            raw[k] = v.strip()
        elif k == "size_m":
            try:
                raw[k] = [float(c) for c in v.split("x")]
            except ValueError:
                raise SceneError(where, k, f"expected XxYxZ in m, got {v!r}") from None
        else:
            try:
                raw[k] = float(v)
            except ValueError:
                raise SceneError(where, k, f"{v!r} is not a number") from None
    return object_from_table(where, "object", raw)
