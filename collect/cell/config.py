"""Typed, validated configuration of the simulated cell and the primitives.

Hydra composes plain dicts (`conf/cell/sim.yaml`); these dataclasses give them types, defaults and
range checks, so a bad value fails at construction with the field's name and accepted range.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


class ConfigError(ValueError):
    """A configuration value outside its accepted range."""


def _check(name: str, value: Any, lo: float | None = None, hi: float | None = None, *, lo_open=False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name}={value!r}: expected a finite number")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ConfigError(
            f"{name}={value!r}: expected {'>' if lo_open else '>='} {lo}" + (f" and <= {hi}" if hi is not None else "")
        )
    if hi is not None and value > hi:
        raise ConfigError(f"{name}={value!r}: expected <= {hi}" + (f" and >= {lo}" if lo is not None else ""))


def _rgb(name: str, value: Any) -> tuple[float, float, float]:
    named = {"blue": (0.08, 0.22, 0.75), "red": (0.75, 0.1, 0.1), "green": (0.1, 0.55, 0.2), "navy": (0.05, 0.08, 0.4)}
    if isinstance(value, str):
        if value not in named:
            raise ConfigError(f"{name}={value!r}: expected one of {sorted(named)} or an [r, g, b] list in [0, 1]")
        return named[value]
    try:
        rgb = tuple(float(v) for v in value)
    except TypeError:
        raise ConfigError(f"{name}={value!r}: expected a colour name or an [r, g, b] list in [0, 1]") from None
    if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
        raise ConfigError(f"{name}={value!r}: expected three components in [0, 1]")
    return rgb  # type: ignore[return-value]


@dataclass(frozen=True)
class GarmentConfig:
    # What garment: a procedural family (collect.cell.garment.FAMILIES; docs/garments.md), or "mesh",
    # a user's flat mesh file at mesh_path with its sidecar keypoints.
    family: str = "tshirt"
    # Sizes, m; each family reads some (docs/garments.md) and None takes its default: the tshirt's
    # 0.30, 0.38, 0.12 are the calibrated shirt. None here, not numbers, so that choosing a family
    # (e.g. `cell.garment.family=dress`) gets that family's defaults and not the shirt's.
    chest_width: float | None = None  # flat width of the body (towel: width; shorts, trousers: the waist)
    body_length: float | None = None  # hem to shoulder (dress: to the strap tops; shorts, trousers: outseam)
    sleeve_length: float | None = None  # shoulder to cuff along the sleeve (shorts, trousers: inseam)
    hem_width: float | None = None  # dress: the hem's flat width; shorts, trousers: each leg opening's
    mesh_path: str | None = None  # family "mesh": an OBJ or PLY file, metres, flat at z = 0
    spacing: float = 0.035  # m, mesh edge length (the resolution; a mesh file keeps its own triangles)
    color: Any = "blue"
    mass: float = 0.10  # kg, the whole garment's (unless areal_density is set)
    # kg/m^2 of the flat garment: when set, the mass is this times the garment's area, so a larger
    # garment of one fabric weighs more (the material presets, conf/garment/material/, set it).
    areal_density: float | None = None
    young: float = 2e5  # Pa, membrane stiffness (stretch and bending)
    poisson: float = 0.3
    # m, shell thickness: sets the bending stiffness (~thickness^3). Calibrated: 0.5 mm, 27x softer
    # in bending than the 1.5 mm of the fast cell (`cell=sim_fast`); jersey bends almost freely.
    thickness: float = 0.5e-3
    damping: float = 1e-4  # elasticity damping
    friction: float = 0.5  # cloth-cloth sliding friction (and cloth-mat when the mat has no priority)
    # m, collision radius of the cloth (half the layer thickness). At 4 mm, 4 of 10 crumples passed
    # the 3.5 cm triangles through each other (interlocked states no pull undoes); 6 mm: 2 of 30.
    radius: float = 0.006
    selfcollide: bool = True

    # Class data, not fields. The procedural families (collect.cell.garment meshes them; docs/garments.md):
    # the sizes each reads, field -> (lo, hi, default) in m, small child to adult XL; and the
    # proportions that keep its outline a simple polygon that looks like the garment, (a, minus, b,
    # lo, hi) for lo <= (a - minus) / b <= hi. "mesh" is a user's own mesh file.
    FAMILY_SIZES = {
        "tshirt": {
            "chest_width": (0.25, 0.65, 0.30),
            "body_length": (0.30, 0.85, 0.38),
            "sleeve_length": (0.06, 0.30, 0.12),
        },
        "longsleeve": {
            "chest_width": (0.25, 0.65, 0.30),
            "body_length": (0.30, 0.85, 0.38),
            "sleeve_length": (0.20, 0.85, 0.28),
        },
        "tank": {"chest_width": (0.25, 0.65, 0.28), "body_length": (0.35, 0.85, 0.40)},
        "dress": {
            "chest_width": (0.22, 0.60, 0.22),
            "body_length": (0.45, 1.40, 0.45),
            "hem_width": (0.25, 1.20, 0.36),
        },
        "shorts": {
            "chest_width": (0.22, 0.60, 0.30),
            "body_length": (0.20, 0.70, 0.30),
            "sleeve_length": (0.03, 0.35, 0.10),
            "hem_width": (0.08, 0.45, 0.17),
        },
        "trousers": {
            "chest_width": (0.20, 0.60, 0.24),
            "body_length": (0.45, 1.20, 0.46),
            "sleeve_length": (0.25, 0.90, 0.32),
            "hem_width": (0.06, 0.35, 0.12),
        },
        "towel": {"chest_width": (0.20, 1.00, 0.45), "body_length": (0.20, 1.60, 0.30)},
    }
    PROPORTIONS = {
        "tshirt": (("body_length", None, "chest_width", 0.9, 1.8), ("sleeve_length", None, "chest_width", 0.25, 0.6)),
        "longsleeve": (
            ("body_length", None, "chest_width", 0.9, 1.8),
            ("sleeve_length", None, "chest_width", 0.6, 1.6),
        ),
        "tank": (("body_length", None, "chest_width", 1.0, 1.8),),
        "dress": (("body_length", None, "chest_width", 1.4, 3.5), ("hem_width", None, "chest_width", 1.0, 2.5)),
        "shorts": (
            ("body_length", "sleeve_length", "chest_width", 0.45, 1.2),
            ("sleeve_length", None, "body_length", 0.05, 0.55),
            ("hem_width", None, "chest_width", 0.3, 0.9),
        ),
        "trousers": (
            ("body_length", "sleeve_length", "chest_width", 0.45, 1.2),
            ("sleeve_length", None, "body_length", 0.55, 0.85),
            ("hem_width", None, "chest_width", 0.25, 0.75),
        ),
        "towel": (),
    }
    FAMILIES = (*FAMILY_SIZES, "mesh")
    SIZE_FIELDS = ("chest_width", "body_length", "sleeve_length", "hem_width")
    MESH_SUFFIXES = (".obj", ".ply")

    def __post_init__(self):
        if not isinstance(self.family, str) or self.family not in self.FAMILIES:
            raise ConfigError(f"garment.family={self.family!r}: expected one of {list(self.FAMILIES)}")
        sizes = self.FAMILY_SIZES.get(self.family, {})
        for f in self.SIZE_FIELDS:
            value = getattr(self, f)
            if value is None:
                continue
            if f not in sizes:  # refused, not ignored: a size that changes nothing is a mistake
                reads = f"it reads {list(sizes)}" if sizes else "its size is the mesh file's"
                raise ConfigError(f"garment.{f}={value!r}: family={self.family!r} has no {f}; {reads}")
            _check(f"garment.{f}", value)
            lo, hi, _ = sizes[f]
            if not lo <= value <= hi:
                raise ConfigError(f"garment.{f}={value!r}: expected >= {lo} and <= {hi} for family={self.family!r}")
        given = self.sizes()
        for a, minus, b, lo, hi in self.PROPORTIONS.get(self.family, ()):
            value = (given[a] - (given[minus] if minus else 0.0)) / given[b]
            if not lo <= value <= hi:
                what = f"({a} - {minus}) / {b}" if minus else f"{a} / {b}"
                sizes_now = ", ".join(f"{k}={v:g}" for k, v in given.items())
                raise ConfigError(
                    f"garment: family={self.family!r} needs {what} in [{lo:g}, {hi:g}]; got {value:.3g} ({sizes_now})"
                )
        if hasattr(self.mesh_path, "__fspath__"):  # a pathlib.Path, kept as the string a log records
            object.__setattr__(self, "mesh_path", str(self.mesh_path))
        if self.family == "mesh":
            path = self.mesh_path
            if not isinstance(path, str) or not path.strip():
                raise ConfigError(f"garment.mesh_path={path!r}: family='mesh' needs the path of an OBJ or PLY file")
            if not path.lower().endswith(self.MESH_SUFFIXES):
                raise ConfigError(
                    f"garment.mesh_path={path!r}: expected a file ending in one of {list(self.MESH_SUFFIXES)}"
                )
        elif self.mesh_path is not None:
            raise ConfigError(
                f"garment.mesh_path={self.mesh_path!r}: only family='mesh' reads a mesh file (family={self.family!r})"
            )
        _check("garment.spacing", self.spacing, 0.005, 0.2, lo_open=True)
        _check("garment.mass", self.mass, 0.0, 10.0, lo_open=True)
        if self.areal_density is not None:
            _check("garment.areal_density", self.areal_density, 0.0, 10.0, lo_open=True)
        _check("garment.young", self.young, 0.0, 1e9, lo_open=True)
        _check("garment.poisson", self.poisson, 0.0, 0.49)
        _check("garment.thickness", self.thickness, 0.0, 0.05, lo_open=True)
        _check("garment.damping", self.damping, 0.0, 1.0)
        _check("garment.friction", self.friction, 0.0, 5.0)
        _check("garment.radius", self.radius, 0.0, 0.05, lo_open=True)
        object.__setattr__(self, "color", _rgb("garment.color", self.color))

    def sizes(self) -> dict[str, float]:
        """The sizes the family reads, m: each one given, or the family's default ({} for a mesh file)."""
        return {
            f: float(default if getattr(self, f) is None else getattr(self, f))
            for f, (_, _, default) in self.FAMILY_SIZES.get(self.family, {}).items()
        }


@dataclass(frozen=True)
class CameraConfig:
    width: int = 640
    height: int = 360
    fovy: float = 42.0  # degrees, vertical (RealSense D415 colour at 640x360)
    distance: float = (
        0.777  # m, camera height above the mat, straight down over the workspace centre (flat mask ~47,000 px)
    )

    def __post_init__(self):
        for f in ("width", "height"):
            v = getattr(self, f)
            if not isinstance(v, int) or isinstance(v, bool) or not 16 <= v <= 4096:
                raise ConfigError(f"camera.{f}={v!r}: expected an integer in [16, 4096]")
        _check("camera.fovy", self.fovy, 1.0, 150.0)
        _check("camera.distance", self.distance, 0.1, 10.0)


@dataclass(frozen=True)
class PhysicsConfig:
    timestep: float = 0.008  # s; 16 ms lets layers pass through each other
    iterations: int = 30
    # Friction cone. Pyramidal cones at cloth-mat friction 1.5 let resting cloth sink up to 18 mm
    # into the mat (soft normal contact); elliptic ones hold it at the surface.
    cone: str = "elliptic"
    # Calibrated: a grippy silicone mat (the fast cell: 0.8, max'ed with the cloth's 0.5 as below).
    mat_friction: float = 1.5
    # MuJoCo mixes a contact's friction as the max of the pair's unless one geom has priority: with
    # the mat's priority above the cloth's, cloth-mat contacts take the mat's friction while
    # cloth-cloth ones keep the cloth's.
    mat_priority: int = 1
    mat_color: Any = (1.0, 0.55, 0.72)  # the pink silicone mat
    rest_speed: float = 0.03  # m/s: the cloth is at rest when no vertex moves faster (averaged over rest_window)
    rest_window: float = 0.1  # s: contact chatter makes instantaneous speeds of a resting cloth reach 0.4 m/s
    settle_timeout: float = 4.0  # s of sim time at most to wait for rest
    max_vertex_speed: float = 50.0  # m/s: beyond this the state is unstable
    sink_tolerance: float = 0.05  # m below the mat surface at which a vertex has fallen through it

    def __post_init__(self):
        _check("physics.timestep", self.timestep, 1e-4, 0.02)
        if not isinstance(self.iterations, int) or not 1 <= self.iterations <= 1000:
            raise ConfigError(f"physics.iterations={self.iterations!r}: expected an integer in [1, 1000]")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ConfigError(f"physics.cone={self.cone!r}: expected 'elliptic' or 'pyramidal'")
        _check("physics.mat_friction", self.mat_friction, 0.0, 5.0)
        if (
            not isinstance(self.mat_priority, int)
            or isinstance(self.mat_priority, bool)
            or not 0 <= self.mat_priority <= 10
        ):
            raise ConfigError(f"physics.mat_priority={self.mat_priority!r}: expected an integer in [0, 10]")
        _check("physics.rest_speed", self.rest_speed, 0.0, 1.0, lo_open=True)
        _check("physics.settle_timeout", self.settle_timeout, 0.0, 60.0)
        _check("physics.rest_window", self.rest_window, 0.0, 1.0)
        _check("physics.max_vertex_speed", self.max_vertex_speed, 1.0, 1e4)
        _check("physics.sink_tolerance", self.sink_tolerance, 0.0, 1.0, lo_open=True)
        object.__setattr__(self, "mat_color", _rgb("physics.mat_color", self.mat_color))


@dataclass(frozen=True)
class ToolConfig:
    speed: float = 1.0  # m/s Cartesian limit (the real arm's joint limits give ~0.5 m/s)
    acceleration: float = 4.0  # m/s^2
    grasp_radius: float = 0.025  # m: vertices this close (horizontally) to the jaws are grasped
    max_grasp_vertices: int = 16  # size of the grasp-constraint pool in the model
    # N of load each grasped vertex holds: a pinch loaded past grasp_strength x the vertices it
    # holds slips out of the jaws (a thin pinch drops a lifted shirt; a bunch holds). 0: never slips.
    # Calibrated on the crumple's spread (README); the fast cell's never slips.
    grasp_strength: float = 0.475
    # m the jaws reach below the top layer in a pick at the surface (a real pinch in a crumpled
    # region takes more than the top layer): 0 takes the top layer, 0.012 the layer under it too.
    grasp_depth: float = 0.0
    # m of relief the cloth under the jaws needs for a pick at the surface to hold: a soft pinch
    # slides over cloth lying flat, and catches a fold, a wrinkle, a layer over another (the height
    # span of the cloth within the grasp radius) or the cloth's free edge. 0: every pinch holds.
    pinch_relief: float = 0.0
    # m: with pinch_relief, the free edge is caught only where an outline vertex lies this close
    # (horizontally) to the jaws: a soft jaw slides under a flat hem it lands on, not one beside it.
    # None: anywhere within the grasp radius.
    edge_catch_radius: float | None = None

    def __post_init__(self):
        _check("tool.speed", self.speed, 0.0, 10.0, lo_open=True)
        _check("tool.acceleration", self.acceleration, 0.0, 100.0, lo_open=True)
        _check("tool.grasp_radius", self.grasp_radius, 0.001, 0.2)
        _check("tool.grasp_strength", self.grasp_strength, 0.0, 1000.0)
        _check("tool.grasp_depth", self.grasp_depth, 0.0, 0.5)
        _check("tool.pinch_relief", self.pinch_relief, 0.0, 0.1)
        if self.edge_catch_radius is not None:
            _check("tool.edge_catch_radius", self.edge_catch_radius, 0.0, 0.2)
        if not isinstance(self.max_grasp_vertices, int) or not 1 <= self.max_grasp_vertices <= 256:
            raise ConfigError(f"tool.max_grasp_vertices={self.max_grasp_vertices!r}: expected an integer in [1, 256]")


@dataclass(frozen=True)
class WorkspaceConfig:
    size_x: float = 0.7  # m
    size_y: float = 0.5  # m

    def __post_init__(self):
        _check("workspace.size_x", self.size_x, 0.05, 5.0)
        _check("workspace.size_y", self.size_y, 0.05, 5.0)


@dataclass(frozen=True)
class LookConfig:
    """Domain randomisation of what the camera sees, drawn per episode from the episode's seed
    (collect.cell.look). Off by default: then garment.color, physics.mat_color, the lights and the
    camera are as configured, and the model is the one from before looks existed."""

    randomize: bool = False
    garment_color: bool = True  # a random base colour (any hue) instead of garment.color
    # the garment's print, one drawn per episode: solid, two_tone (upper and lower half), stripes, checks
    patterns: Any = ("solid", "two_tone", "stripes", "checks")
    mat_color: bool = True  # a random light mat colour instead of physics.mat_color
    mat_texture: float = 0.08  # the mat's checker texture: its squares' brightness differs by up to this
    light_intensity: Any = (0.7, 1.3)  # the lights' brightness, x the default, uniform in [lo, hi]
    light_tilt: float = 30.0  # degrees from straight down of the directional light, at a random azimuth
    camera_shift: float = 0.01  # m, uniform +- of the camera's x and y over the workspace centre
    camera_height: float = 0.01  # m, uniform +- of its height

    PATTERNS = ("solid", "two_tone", "stripes", "checks")

    def __post_init__(self):
        for f in ("randomize", "garment_color", "mat_color"):
            if not isinstance(getattr(self, f), bool):
                raise ConfigError(f"look.{f}={getattr(self, f)!r}: expected true or false")
        patterns = (self.patterns,) if isinstance(self.patterns, str) else tuple(self.patterns)
        if not patterns or any(p not in self.PATTERNS for p in patterns):
            raise ConfigError(f"look.patterns={list(patterns)!r}: expected a non-empty list of {list(self.PATTERNS)}")
        object.__setattr__(self, "patterns", patterns)
        _check("look.mat_texture", self.mat_texture, 0.0, 0.3)
        try:
            lo, hi = (float(v) for v in self.light_intensity)
        except (TypeError, ValueError):
            raise ConfigError(f"look.light_intensity={self.light_intensity!r}: expected [lo, hi]") from None
        if not 0.2 <= lo <= hi <= 2.0:
            raise ConfigError(f"look.light_intensity={[lo, hi]!r}: expected 0.2 <= lo <= hi <= 2.0")
        object.__setattr__(self, "light_intensity", (lo, hi))
        _check("look.light_tilt", self.light_tilt, 0.0, 60.0)
        _check("look.camera_shift", self.camera_shift, 0.0, 0.05)
        _check("look.camera_height", self.camera_height, 0.0, 0.05)


@dataclass(frozen=True)
class SimCellConfig:
    garment: GarmentConfig = field(default_factory=GarmentConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    tool: ToolConfig = field(default_factory=ToolConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    look: LookConfig = field(default_factory=LookConfig)

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any] | None = None) -> SimCellConfig:
        """Build from a (Hydra) mapping; unknown keys are errors, not silently dropped."""
        raw = dict(raw or {})
        parts = {}
        for f in dataclasses.fields(cls):
            sub = raw.pop(f.name, None) or {}
            sub_cls = f.default_factory  # type: ignore[misc]
            known = {g.name for g in dataclasses.fields(sub_cls)}
            unknown = set(sub) - known
            if unknown:
                raise ConfigError(f"{f.name}: unknown key(s) {sorted(unknown)}; expected some of {sorted(known)}")
            parts[f.name] = sub_cls(**{k: _plain(v) for k, v in dict(sub).items()})
        raw = {k: v for k, v in raw.items() if not str(k).startswith("_")}  # Hydra's _target_, _convert_, ...
        if raw:
            raise ConfigError(
                f"cell: unknown key(s) {sorted(raw)}; expected some of {[f.name for f in dataclasses.fields(cls)]}"
            )
        return cls(**parts)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _plain(v: Any) -> Any:
    """OmegaConf ListConfig → list, so colour lists validate like plain ones."""
    if hasattr(v, "__iter__") and not isinstance(v, (str, bytes, dict)):
        return list(v)
    return v


@dataclass(frozen=True)
class PrimitiveConfig:
    """Heights and speeds of the paper's primitives (appendix "Action Primitive Details")."""

    approach_height: float = 0.2  # m above the mat: the fixed initial pose
    lift_height: float = 0.1  # m raised after grasping
    fold_depth: float = 0.1  # m below the surface point the folding pick may go
    fold_speed_factor: float = 0.25  # folding translation is 4x slower
    drop_height: float = 0.3  # m above the workspace centre for drops and crumples
    crumple_drops: int = 6
    crumple_offset: float = 0.1  # m, uniform +- offset of each crumple grasp
    recenter_threshold_px: float = 100.0
    recenter_noise_px: float = 12.5
    recenter_inset_px: float = 15.0  # a recentering pick aimed from beside the garment lands this far inside its edge

    def __post_init__(self):
        for f in ("approach_height", "lift_height", "fold_depth", "drop_height", "crumple_offset"):
            _check(f"primitives.{f}", getattr(self, f), 0.0, 2.0)
        _check("primitives.fold_speed_factor", self.fold_speed_factor, 0.0, 1.0, lo_open=True)
        if not isinstance(self.crumple_drops, int) or not 0 <= self.crumple_drops <= 100:
            raise ConfigError(f"primitives.crumple_drops={self.crumple_drops!r}: expected an integer in [0, 100]")
        _check("primitives.recenter_threshold_px", self.recenter_threshold_px, 0.0, 10000.0)
        _check("primitives.recenter_noise_px", self.recenter_noise_px, 0.0, 1000.0)
        _check("primitives.recenter_inset_px", self.recenter_inset_px, 0.0, 1000.0)


# ---- typed parameters of policies (and anything else built from a flat Hydra mapping) --------


def param(
    default: Any = dataclasses.MISSING,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    doc: str = "",
):
    """A dataclass field with an accepted range (checked by `parse`)."""
    return field(default=default, metadata={"range": (lo, hi, lo_open), "doc": doc})


_TYPES = {"bool": bool, "int": int, "float": float, "str": str}


def parse(cls, raw: Mapping[str, Any] | None, prefix: str):
    """An instance of dataclass `cls` from a (Hydra) mapping, every value checked against the
    field's type and range; an unknown key, a wrong type or a value out of range raises a
    ConfigError naming `prefix.key` and what was expected. Booleans accept true/false only."""
    raw = {k: v for k, v in dict(raw or {}).items() if not str(k).startswith("_")}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise ConfigError(f"{prefix}: unknown key(s) {unknown}; expected some of {sorted(fields)}")
    out = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}"
        if raw.get(name) == "???":  # Hydra's mandatory value, never given
            raise ConfigError(f"{key}: missing; it has no default")
        if name not in raw:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:  # type: ignore[misc]
                raise ConfigError(f"{key}: missing; it has no default")
            continue
        value = raw[name]
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        optional = kind.endswith("| None")
        kind = kind.replace("| None", "").strip()
        if value is None and optional:
            out[name] = None
            continue
        if kind == "bool":
            if not isinstance(value, bool):
                raise ConfigError(f"{key}={_show(value)}: expected true or false")
        elif kind in ("int", "float"):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{key}={_show(value)}: expected {'an integer' if kind == 'int' else 'a number'}")
            if kind == "int":
                if not float(value).is_integer():
                    raise ConfigError(f"{key}={_show(value)}: expected an integer")
                value = int(value)
            else:
                value = float(value)
            lo, hi, lo_open = f.metadata.get("range", (None, None, False))
            if lo is not None or hi is not None:
                _check(key, value, lo, hi, lo_open=lo_open)
        elif kind == "str":
            if not isinstance(value, str):
                raise ConfigError(f"{key}={_show(value)}: expected a string")
        elif kind != "Any":
            raise TypeError(f"{cls.__name__}.{name}: unsupported parameter type {kind!r}")
        out[name] = value
    try:
        return cls(**out)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{prefix}: {err}") from err


def _show(value: Any) -> str:
    return value if isinstance(value, str) else repr(value)


def defaults_of(cls) -> dict[str, Any]:
    """The dataclass's defaults as a plain mapping (a required field maps to Hydra's '???')."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            out[f.name] = f.default_factory()  # type: ignore[misc]
        else:
            out[f.name] = "???"
    return out
