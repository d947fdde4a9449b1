"""Terrain classes: physical parameters, defined once.

A :class:`TerrainSpec` describes a terrain class physically; ``stability_nav.envs.heightfield`` turns it and a
seed into a MuJoCo heightfield. The four classes of the paper are in :data:`TERRAIN_CLASSES`. Users define
their own with the same dataclass, or with a YAML/TOML/JSON file whose keys are the dataclass fields, or a class
(``base: pavement``) and the fields that differ from it (see :func:`load_terrain`, "Terrain spec files" in
``docs/simulation.md``, ``experiments/terrains/gravel.yaml`` and ``pavement_potholes.yaml``).

Why the default values are plausible (sources: ../shared/reference/terrain.md):

* Roughness follows ISO 8608: displacement PSD ``G_d(n) = G_d(n0) (n/n0)^-w`` with ``n0 = 0.1`` cycles/m, over
  the standard's usual fit range up to 2.83 cycles/m (wavelengths >= 0.35 m, ``roughness_max_cpm``): the class
  level describes nothing finer, and a tyre envelops shorter undulations (Pacejka, *Tire and Vehicle
  Dynamics*, ch. 10). Extending the spectrum to the 5 cm grid's 10 cycles/m shook the simulated robot at
  walking speed as the paper's robot is not shaken (its 0.5 m/s C3 is almost always 0; see
  ``experiments/paper_reproduction/results.md``, "The world"). ``pavement`` is class B (64e-6 m^3,
  "good road, pavement", ISO's w = 2). ``grass`` is the top of class D (2048e-6 m^3, "grass field",
  512-2048e-6 m^3) with the waviness measured on pasture, w = 1.6 (Wong, *Theory of Ground Vehicles*, table of
  terrain PSDs ``S = C_sp * Omega^-N`` after Van Deusen: pasture and ploughed field N = 1.6, highways
  N = 2.1): a field keeps more short-wavelength roughness (tufts, hummocks) than a road. ``dirt`` is the top
  of class E (8192e-6 m^3, "very poor, rough dirt track", 2048-8192e-6 m^3). ``dirt_rocks`` is
  class-E-centre dirt (4096e-6 m^3) plus rocks. Grass and dirt sit inside these sourced ranges where each
  one's C3 relative to dirt_rocks at the same speed matches the same ratio of the paper's Table I. Within its
  sourced range, roughness moves C3; friction and contact softness barely do.
* Rocks: scattered stones 3-12 cm high (about a fifth to three quarters of the 0.165 m wheel radius),
  5-15 cm in radius, 1.5 per m^2 ("a few per square metre in rocky patches"), as heightfield bumps.
* Potholes (:class:`PotholeSpec`): bowl-shaped pits sized by ASTM D6433's severity table (diameter 0.1-0.75 m,
  depth 13-50 mm at low and medium severity), at a density that is the site's. Plain class B pavement keeps C3
  at 0, as do jointed slabs; potholes are the sourced pavement defect that moves the
  marker. The pavement class has medium ones at 0.03 per m^2, the density whose Table I lies closest to the
  paper's (``experiments/paper_reproduction/results.md``); the other classes have none.
* Coulomb friction priors (tyre on surface): concrete 0.85, dirt 0.6, grass 0.36.
* Compliance: MuJoCo contact ``solref = (timeconst, dampratio)`` on the terrain geom. Pavement keeps
  MuJoCo's default stiffness (0.02 s); loose dirt is softer (0.03 s); grass softest (0.05 s) with more
  damping. Every time constant is well above twice the 1/600 s physics step.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import tomllib
import yaml

from stability_nav.errors import ConfigError, ConfigFileNotFoundError

#: ISO 8608 reference spatial frequency (cycles/m).
ISO8608_N0 = 0.1
#: Upper end of ISO 8608's usual fit range (cycles/m): wavelengths >= 0.35 m; the class level says nothing finer.
ISO8608_MAX_CPM = 2.83

#: Geometric-mean G_d(n0) per ISO 8608 class, in m^3.
ISO8608_CLASSES: dict[str, float] = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}


@dataclass(frozen=True)
class RockSpec:
    """Scattered rocks, modelled as half-ellipsoid bumps in the heightfield.

    Attributes:
        density_per_m2: Mean number of rocks per square metre (Poisson).
        height_range_m: Uniform range of rock heights (m).
        radius_range_m: Uniform range of rock footprint radii (m).
    """

    density_per_m2: float = 0.0
    height_range_m: tuple[float, float] = (0.03, 0.12)
    radius_range_m: tuple[float, float] = (0.05, 0.15)


@dataclass(frozen=True)
class SlabSpec:
    """Jointed concrete slabs: square slabs whose edges sit at slightly different heights (joint faulting).

    Each slab is lifted by its own uniform draw from ``[-fault_m / 2, fault_m / 2]``, so the step across a joint
    is at most ``fault_m`` (on average a third of it). Joints are not grooves: at heightfield resolution a step
    between neighbouring slabs is what a wheel meets.

    Attributes:
        length_m: Slab edge length (m); 0 = no slabs. Sidewalk contraction joints are cut at about the walk's
            width, 1.2-1.8 m (4-6 ft); road slabs are 4.5 m or longer.
        fault_m: Largest step between neighbouring slabs (m). Faulting of jointed concrete is a few mm
            (rehabilitation triggers around 2.5-4 mm); 6 mm (1/4 in) is the largest level change ADA standard
            303.2 lets a walking surface keep without bevelling.
    """

    length_m: float = 0.0
    fault_m: float = 0.0


@dataclass(frozen=True)
class PotholeSpec:
    """Scattered potholes: bowl-shaped holes in a paved surface, modelled as half-ellipsoid pits in the heightfield.

    The size ranges follow the pothole severity table of ASTM D6433 (road and parking-lot pavement condition
    index surveys): average diameter 100-200, 200-450 and 450-750 mm, maximum depth 13-25 mm (low severity),
    25-50 mm (medium) and over 50 mm (high); the FHWA Distress Identification Manual for the LTPP (2003) rates
    potholes by the same depths and calls a hole a pothole from 150 mm across. How many a surface has is a
    property of the site; no standard gives a typical density.

    Attributes:
        density_per_m2: Mean number of potholes per square metre (Poisson); 0 = none.
        depth_range_m: Uniform range of the depth at a pothole's centre (m).
        diameter_range_m: Uniform range of pothole diameters (m).
    """

    density_per_m2: float = 0.0
    depth_range_m: tuple[float, float] = (0.013, 0.025)
    diameter_range_m: tuple[float, float] = (0.1, 0.45)


#: Nested parts that are left out of :meth:`TerrainSpec.to_dict` while they are off, so the spec (and the trial
#: metadata of every bag that records it) reads the same as before the part existed.
_OPTIONAL_PARTS = ("potholes",)


@dataclass(frozen=True)
class TerrainSpec:
    """Physical parameters of one terrain class.

    Attributes:
        name: Class name (used in file names, datasets and CLI).
        roughness_gd0_m3: ISO 8608 displacement PSD at n0 = 0.1 cycles/m (m^3).
        waviness: ISO 8608 PSD exponent w (2 for most surfaces).
        roughness_max_cpm: Highest spatial frequency of the roughness (cycles/m); the field has no
            content above it. Default: ISO 8608's fit range, 2.83 cycles/m (wavelengths >= 0.35 m). Values
            above the cell's Nyquist frequency (0.5 / cell_size_m) keep the whole band the grid resolves.
        friction: Coulomb friction of tyre on surface.
        solref_timeconst_s: Contact time constant (s); larger is softer.
        solref_dampratio: Contact damping ratio.
        rocks: Rock field (density 0 = none).
        slabs: Concrete slab joints (length 0 = none).
        potholes: Potholes in a paved surface (density 0 = none).
        cell_size_m: Heightfield cell size (m); 0.05 or finer resolves rocks.
        description: What the class stands for and why its values are plausible.
    """

    name: str
    roughness_gd0_m3: float
    waviness: float = 2.0
    roughness_max_cpm: float = ISO8608_MAX_CPM
    friction: float = 0.8
    solref_timeconst_s: float = 0.02
    solref_dampratio: float = 1.0
    rocks: RockSpec = field(default_factory=RockSpec)
    slabs: SlabSpec = field(default_factory=SlabSpec)
    potholes: PotholeSpec = field(default_factory=PotholeSpec)
    cell_size_m: float = 0.05
    description: str = ""

    def __post_init__(self) -> None:
        checks = [
            (self.roughness_gd0_m3 >= 0, f"roughness_gd0_m3 must be >= 0, got {self.roughness_gd0_m3!r}"),
            (0 < self.waviness < 5, f"waviness must lie in (0, 5), got {self.waviness!r}"),
            (
                0.1 <= self.roughness_max_cpm <= 1000,
                f"roughness_max_cpm must lie in [0.1, 1000] cycles/m, got {self.roughness_max_cpm!r}",
            ),
            (0 < self.friction <= 3, f"friction must lie in (0, 3], got {self.friction!r}"),
            (self.solref_timeconst_s > 0, f"solref_timeconst_s must be > 0, got {self.solref_timeconst_s!r}"),
            (self.solref_dampratio > 0, f"solref_dampratio must be > 0, got {self.solref_dampratio!r}"),
            (0.005 <= self.cell_size_m <= 0.05, f"cell_size_m must lie in [0.005, 0.05], got {self.cell_size_m!r}"),
            (self.rocks.density_per_m2 >= 0, "rocks.density_per_m2 must be >= 0"),
            (
                self.slabs.length_m == 0 or 4 * self.cell_size_m <= self.slabs.length_m <= 50,
                f"slabs.length_m must be 0 (none) or lie in [4 cells, 50 m], got {self.slabs.length_m!r}",
            ),
            (0 <= self.slabs.fault_m <= 0.05, f"slabs.fault_m must lie in [0, 0.05] m, got {self.slabs.fault_m!r}"),
            (self.potholes.density_per_m2 >= 0, "potholes.density_per_m2 must be >= 0"),
            (
                _is_range(self.potholes.depth_range_m, 1e-9, 0.3),
                f"potholes.depth_range_m must be (low, high) with 0 < low <= high <= 0.3 m, "
                f"got {self.potholes.depth_range_m!r}",
            ),
            (
                _is_range(self.potholes.diameter_range_m, 2 * self.cell_size_m, 5.0),
                f"potholes.diameter_range_m must be (low, high) with 2 cells <= low <= high <= 5 m, "
                f"got {self.potholes.diameter_range_m!r}",
            ),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"Terrain {self.name!r}: {msg}.")

    def to_dict(self) -> dict:
        """The spec as plain data; a part in ``_OPTIONAL_PARTS`` is left out while it is off (its defaults)."""
        d = asdict(self)
        for key in _OPTIONAL_PARTS:
            if getattr(self, key) == type(getattr(self, key))():
                del d[key]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TerrainSpec:
        """Build a spec from a mapping (as read from JSON/YAML/TOML); rejects unknown keys.

        ``base: <class name>`` starts from that class of :data:`TERRAIN_CLASSES`: the other keys replace its fields,
        a nested part (``rocks``, ``slabs``, ``potholes``) key by key, and ``iso_class`` its roughness.
        """
        if not isinstance(d, dict):
            raise ConfigError(f"Terrain spec must be a mapping, got {type(d).__name__}.")
        d = dict(d)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known - {"iso_class", "base"})
        if unknown:
            valid = sorted(known | {"iso_class", "base"})
            raise ConfigError(f"Terrain spec has unknown keys {unknown}; valid keys: {valid}.")
        if "base" in d:
            d = _over_base(d)
        if "iso_class" in d:
            iso = str(d.pop("iso_class")).upper()
            if iso not in ISO8608_CLASSES:
                raise ConfigError(f"Unknown ISO 8608 class {iso!r}; valid: {sorted(ISO8608_CLASSES)}.")
            d.setdefault("roughness_gd0_m3", ISO8608_CLASSES[iso])
        if "name" not in d or "roughness_gd0_m3" not in d:
            raise ConfigError("Terrain spec needs 'name' and 'roughness_gd0_m3' (or 'iso_class').")
        for key in _FLOAT_KEYS & set(d):
            d[key] = _as_float(key, d[key])
        parts = {
            key: _part(d.pop(key, None), key, kind)
            for key, kind in zip(_PART_KEYS, (RockSpec, SlabSpec, PotholeSpec), strict=True)
        }
        try:
            return cls(**parts, **d)
        except TypeError as err:
            raise ConfigError(f"Terrain spec is malformed: {err}.") from err


_PART_KEYS = ("rocks", "slabs", "potholes")


def _over_base(d: dict) -> dict:
    """The fields of the terrain class named by ``d["base"]`` with ``d``'s keys over them (parts key by key)."""
    d = dict(d)
    base = d.pop("base")
    if base not in TERRAIN_CLASSES:
        names = ", ".join(TERRAIN_CLASSES)
        raise ConfigError(f"Terrain spec base {base!r} is not a terrain class; use one of {names}.")
    merged = asdict(TERRAIN_CLASSES[base])
    if "iso_class" in d:
        merged.pop("roughness_gd0_m3")
    for key, value in d.items():
        merged[key] = {**merged[key], **value} if key in _PART_KEYS and isinstance(value, dict) else value
    return merged


def _is_range(r, lo: float, hi: float) -> bool:
    """Whether ``r`` is a pair of numbers ``(a, b)`` with ``lo <= a <= b <= hi``."""
    try:
        a, b = (float(x) for x in r)
    except (TypeError, ValueError):
        return False
    return lo <= a <= b <= hi


def _part(value, key: str, kind: type) -> RockSpec | SlabSpec | PotholeSpec:
    """A nested spec (``rocks``, ``slabs``, ``potholes``) from a mapping, or a ConfigError naming the key."""
    value = value or {}
    if not isinstance(value, dict):
        raise ConfigError(f"Terrain spec {key!r} must be a mapping.")
    known = {f.name for f in fields(kind)}
    if set(value) - known:
        raise ConfigError(f"Terrain spec {key!r} has unknown keys {sorted(set(value) - known)}.")
    try:
        return kind(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in value.items()})
    except TypeError as err:
        raise ConfigError(f"Terrain spec {key!r} is malformed: {err}.") from err


_FLOAT_KEYS = {
    "roughness_gd0_m3",
    "waviness",
    "roughness_max_cpm",
    "friction",
    "solref_timeconst_s",
    "solref_dampratio",
    "cell_size_m",
}


def _as_float(key: str, value) -> float:
    """Numbers from files (YAML 1.1 reads ``1e-4`` as a string) -> float, or a ConfigError naming the key."""
    try:
        return float(value)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"Terrain spec key {key!r} must be a number, got {value!r}.") from err


#: PSD exponent measured on pasture (Wong, Theory of Ground Vehicles, after Van Deusen): N = 1.6.
PASTURE_WAVINESS = 1.6
#: Grass roughness: the top of ISO 8608 class D ("grass field", 512-2048e-6 m^3).
GRASS_GD0_M3 = 2 * ISO8608_CLASSES["D"]
#: Dirt roughness: the top of ISO 8608 class E ("very poor, rough dirt track", 2048-8192e-6 m^3).
DIRT_GD0_M3 = 2 * ISO8608_CLASSES["E"]

TERRAIN_CLASSES: dict[str, TerrainSpec] = {
    "pavement": TerrainSpec(
        name="pavement",
        roughness_gd0_m3=ISO8608_CLASSES["B"],
        friction=0.85,
        solref_timeconst_s=0.02,
        solref_dampratio=1.0,
        potholes=PotholeSpec(density_per_m2=0.03, depth_range_m=(0.025, 0.05), diameter_range_m=(0.2, 0.75)),
        description="Asphalt/concrete: ISO 8608 class B with medium potholes (ASTM D6433), 0.03 per m^2.",
    ),
    "grass": TerrainSpec(
        name="grass",
        roughness_gd0_m3=GRASS_GD0_M3,
        waviness=PASTURE_WAVINESS,
        friction=0.36,
        solref_timeconst_s=0.05,
        solref_dampratio=1.2,
        description="Grass field: top of ISO 8608 class D, pasture waviness 1.6, grass friction 0.36, soft and damped.",
    ),
    "dirt": TerrainSpec(
        name="dirt",
        roughness_gd0_m3=DIRT_GD0_M3,
        friction=0.6,
        solref_timeconst_s=0.03,
        solref_dampratio=1.0,
        description="Rough dirt track: top of ISO 8608 class E, dirt friction 0.6, somewhat soft.",
    ),
    "dirt_rocks": TerrainSpec(
        name="dirt_rocks",
        roughness_gd0_m3=ISO8608_CLASSES["E"],
        friction=0.6,
        solref_timeconst_s=0.03,
        solref_dampratio=1.0,
        rocks=RockSpec(density_per_m2=1.5, height_range_m=(0.03, 0.12), radius_range_m=(0.05, 0.15)),
        description="Dirt (class E centre) with scattered stones 3-12 cm high, 1.5 per m^2.",
    ),
}

#: Terrain class names in the paper's order of roughness.
TERRAIN_NAMES: tuple[str, ...] = tuple(TERRAIN_CLASSES)

_READERS = {
    ".yaml": lambda text: yaml.safe_load(text),
    ".yml": lambda text: yaml.safe_load(text),
    ".toml": lambda text: tomllib.loads(text),
    ".json": lambda text: json.loads(text),
}


def load_terrain(name_or_path: str | Path) -> TerrainSpec:
    """Return a terrain class by name, or read a user spec from a YAML, TOML or JSON file.

    Raises:
        ConfigError: unknown name (lists the valid ones), unreadable or malformed file.
    """
    key = str(name_or_path)
    if key in TERRAIN_CLASSES:
        return TERRAIN_CLASSES[key]
    path = Path(key)
    if path.suffix.lower() not in _READERS:
        raise ConfigError(
            f"Unknown terrain {key!r}: valid classes are {', '.join(TERRAIN_NAMES)}, "
            "or give the path of a .yaml/.toml/.json terrain spec file."
        )
    if not path.is_file():
        raise ConfigFileNotFoundError(f"Terrain spec file {key!r} does not exist.")
    try:
        data = _READERS[path.suffix.lower()](path.read_text())
    except (yaml.YAMLError, tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f"Terrain spec file {key!r} is malformed: {first}.") from err
    return TerrainSpec.from_dict(data)
