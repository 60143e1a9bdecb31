"""A terrain map: which soil lies where, and the share of each soil under each track.

The map (``plant.terrain_map``, a file in config/terrain_maps/) has a default soil and
regions of other soils: polygons (a later region covers an earlier one) and/or a raster
image whose colours a legend names. Only the plant (the ground the tracks shear) and
the evaluation (the soil under each track in trajectory.csv) read it: the localiser, the
slip filter and the controllers are not told where the soil changes.

Each track's contact patch is taken as its centre line, length L at y = -b/2 (right) or
+b/2 (left) in the body frame; a soil's share is the fraction of that length over it,
exact for polygons (the line is cut at every polygon edge it crosses and each piece's
midpoint is classified) and sampled at a quarter of a cell for a raster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from matplotlib.path import Path as MplPath
from numpy.typing import NDArray

from fitorobot_nav.core.sim.params import TerrainParams
from fitorobot_nav.core.sim.terrain import SlipProcess
from fitorobot_nav.core.sim.terramechanics import SoilParams, compaction_resistance

FloatArray = NDArray[np.float64]
G = 9.81


@dataclass(frozen=True)
class Region:
    soil: str
    polygon: FloatArray  # (K, 2) vertices [m], world frame


@dataclass(frozen=True)
class Raster:
    soils: NDArray[np.int64]  # (rows, cols) index into ``names`` (row 0 at the top: max y)
    names: tuple[str, ...]  # the legend's soils
    origin: tuple[float, float]  # world position of the image's lower-left corner [m]
    resolution_m: float


@dataclass(frozen=True)
class TerrainMap:
    default: str
    regions: tuple[Region, ...] = ()
    raster: Raster | None = None
    soil_names: tuple[str, ...] = field(default=())  # every soil the map uses, default first

    def __post_init__(self) -> None:
        names = [self.default, *(r.soil for r in self.regions), *(self.raster.names if self.raster else ()),
                 *self.soil_names]
        object.__setattr__(self, "soil_names", tuple(dict.fromkeys(names)))

    def index(self, name: str) -> int:
        return self.soil_names.index(name)

    def soil_at(self, xy: FloatArray) -> NDArray[np.int64]:
        """Soil index (into soil_names) at world points xy (P, 2)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        out = np.full(len(xy), self.index(self.default), dtype=np.int64)
        if self.raster is not None:
            r = self.raster
            col = np.floor((xy[:, 0] - r.origin[0]) / r.resolution_m).astype(int)
            row = r.soils.shape[0] - 1 - np.floor((xy[:, 1] - r.origin[1]) / r.resolution_m).astype(int)
            inside = (col >= 0) & (col < r.soils.shape[1]) & (row >= 0) & (row < r.soils.shape[0])
            lut = np.array([self.index(n) for n in r.names], dtype=np.int64)
            out[inside] = lut[r.soils[row[inside], col[inside]]]
        for reg in self.regions:
            out[MplPath(reg.polygon).contains_points(xy)] = self.index(reg.soil)
        return out

    def _cuts(self, a: FloatArray, b: FloatArray) -> FloatArray:
        """Parameters u in (0, 1) where the segment a-b crosses a polygon edge or a raster line."""
        d = b - a
        us: list[FloatArray] = []
        for reg in self.regions:
            p = reg.polygon
            q = np.roll(p, -1, axis=0)
            e = q - p
            den = d[0] * e[:, 1] - d[1] * e[:, 0]
            ok = np.abs(den) > 1e-15
            w = p - a
            u = np.where(ok, (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / np.where(ok, den, 1.0), -1.0)
            v = np.where(ok, (w[:, 0] * d[1] - w[:, 1] * d[0]) / np.where(ok, den, 1.0), -1.0)
            us.append(u[ok & (u > 0) & (u < 1) & (v >= 0) & (v <= 1)])
        if self.raster is not None:
            length = float(np.hypot(*d))
            n = max(1, int(math.ceil(4 * length / self.raster.resolution_m)))
            us.append(np.linspace(0.0, 1.0, n + 1)[1:-1])
        return np.sort(np.concatenate(us)) if us else np.zeros(0)

    def shares_on_segment(self, a: FloatArray, b: FloatArray) -> FloatArray:
        """Fraction of the segment a-b over each soil (len(soil_names),), summing to 1."""
        u = np.concatenate([[0.0], self._cuts(a, b), [1.0]])
        mid = 0.5 * (u[1:] + u[:-1])
        soil = self.soil_at(a[None, :] + mid[:, None] * (b - a)[None, :])
        out = np.zeros(len(self.soil_names))
        np.add.at(out, soil, np.diff(u))
        return out

    def track_shares(self, pose: FloatArray, b: float, length: float) -> FloatArray:
        """(2 tracks: right, left; soils) shares under each track of a robot at pose."""
        x, y, th = (float(v) for v in pose[:3])
        c, s = math.cos(th), math.sin(th)
        out = np.empty((2, len(self.soil_names)))
        for j, yj in enumerate((-0.5 * b, 0.5 * b)):
            cx, cy = x - s * yj, y + c * yj
            h = 0.5 * length
            a = np.array([cx - c * h, cy - s * h])
            e = np.array([cx + c * h, cy + s * h])
            out[j] = self.shares_on_segment(a, e)
        return out

    def dominant(self, shares: FloatArray) -> list[str]:
        """The soil with the largest share under each track."""
        return [self.soil_names[int(k)] for k in np.argmax(shares, axis=-1)]


@dataclass(frozen=True)
class TrackSoilMix:
    """Per-track soil parameters for the dynamic plant, relative to its base soil: the
    factors on the shear strength tau_max = c + p tan(phi) and on the modulus K (each
    soil's share of the track's length), and the ground resistance per track (each
    soil's compaction resistance, scaled by its share, plus its rolling resistance)."""

    terrain_map: TerrainMap
    soils: dict[str, SoilParams]
    base: SoilParams
    b: float
    length: float
    width: float
    load_n: float  # per track
    belly_clearance_m: float = 0.10

    def track_load(self, soil: SoilParams) -> float:
        """The load a track carries on ``soil``: all of it, unless it would sink deeper than
        the belly clearance h; then the tracks sink to h (Bekker: p = k h^n) and the belly
        carries the rest (high-centring, the way a tracked vehicle bogs on flat ground:
        Bekker's compaction resistance W z0 / (L (n + 1)) alone needs z0 of tens of cm
        to exceed the thrust W tan(phi))."""
        k = 1000.0 * soil.k_c_kn / self.width + 1000.0 * soil.k_phi_kn
        if k <= 0:
            return self.load_n
        return float(min(self.load_n, k * self.belly_clearance_m ** soil.n * self.width * self.length))

    def per_soil(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Per soil of the map: shear strength tau_max [Pa], modulus K [m], the ground resistance
        per track [N] (compaction, rolling) and the belly's drag per track [N] (the load it
        carries times tan(phi), the soil's friction on the hull; 0 where the tracks carry all)."""
        names = self.terrain_map.soil_names
        tau, k, r, belly = [], [], [], []
        for n in names:
            soil = self.soils[n]
            w_t = self.track_load(soil)
            tan_phi = math.tan(math.radians(soil.friction_angle_deg))
            tau.append(1000.0 * soil.cohesion_kpa + w_t / (self.width * self.length) * tan_phi)
            k.append(soil.shear_modulus_m)
            r.append(compaction_resistance(soil, w_t, self.width, self.length) + soil.rolling_resistance * w_t)
            belly.append((self.load_n - w_t) * tan_phi)
        return np.array(tau), np.array(k), np.array(r), np.array(belly)

    def __call__(self, pose: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(factors (2 fields: strength, K; 2 tracks), ground resistance (2,) [N], shares (2, soils),
        the belly's drag (2,) [N])."""
        shares = self.terrain_map.track_shares(pose, self.b, self.length)
        tau, k, r, belly = self.per_soil()
        p = self.load_n / (self.width * self.length)
        tau0 = 1000.0 * self.base.cohesion_kpa + p * math.tan(math.radians(self.base.friction_angle_deg))
        factors = np.stack([shares @ tau / tau0, shares @ k / self.base.shear_modulus_m])
        return factors, shares @ r, shares, shares @ belly


@dataclass
class KinematicSoilMix:
    """The kinematic plant's slips on a terrain map: each soil's own slip process (its
    config/terrains/ parameters: median, OU components, bounds, turn gain; the book's Table 2.1
    medians), all stepped every physics step so that the random stream does not depend on the
    route, and each track's slip the mix of the soils' slips by their shares of its length (as the
    dynamic plant mixes the soils' shear parameters). The soils under the tracks are refreshed
    every ``period_s`` (the dynamic plant's 0.1 s)."""

    terrain_map: TerrainMap
    processes: tuple[SlipProcess, ...]  # one per terrain_map.soil_names
    b: float
    length: float
    period_s: float = 0.1
    shares: FloatArray | None = None
    _next_t: float = 0.0

    @staticmethod
    def make(terrain_map: TerrainMap, terrains: dict[str, TerrainParams], b: float, length: float,
             rng: np.random.Generator) -> KinematicSoilMix:
        procs = tuple(SlipProcess(terrains[n], rng) for n in terrain_map.soil_names)
        return KinematicSoilMix(terrain_map, procs, b, length)

    def step(self, t: float, pose: FloatArray, dt: float, turn_rate: float) -> FloatArray:
        """Each track's slip (2,) after dt, at the pose at the step's start."""
        if self.shares is None or t + 1e-9 >= self._next_t:
            self.shares = self.terrain_map.track_shares(pose, self.b, self.length)
            self._next_t = t + self.period_s
        values = np.stack([p.step(dt, turn_rate) for p in self.processes])  # (soils, 2 tracks)
        return np.asarray(np.einsum("js,sj->j", self.shares, values), dtype=float)


def load_terrain_params(names: tuple[str, ...], terrains_dir: str) -> dict[str, TerrainParams]:
    """Each soil's whole terrain file (``terrains_dir``/<soil>.yaml): the kinematic plant's slip
    process and the dynamic plant's ``soil``. ValueError names the file."""
    from pathlib import Path

    import yaml

    from fitorobot_nav.params import ConfigError, from_mapping

    out = {}
    for name in names:
        f = Path(terrains_dir) / f"{name}.yaml"
        try:
            raw = yaml.safe_load(f.read_text(encoding="utf-8")) or {}
            out[name] = from_mapping(TerrainParams, raw, where=f"terrain {name}")
        except (OSError, yaml.YAMLError, ConfigError) as exc:
            raise ValueError(f"terrain {f}: {exc}") from None
    return out


def terrain_map_from_mapping(data: dict, known_soils: tuple[str, ...], where: str,  # type: ignore[type-arg]
                             raster: Raster | None = None) -> TerrainMap:
    """A map from its YAML form (default, regions: [{soil, polygon}]); the raster, if any,
    is decoded by the caller (it reads the image). ValueError names the key."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: a terrain map is a mapping (default, regions, raster)")
    unknown = sorted(set(data) - {"default", "regions", "raster", "description"})
    if unknown:
        raise ValueError(f"{where}: unknown key {unknown[0]!r} (allowed: default, regions, raster, description)")
    default = str(data.get("default", ""))
    if default not in known_soils:
        raise ValueError(f"{where}: default {default!r} is not a soil of config/terrains/ ({', '.join(known_soils)})")
    regions = []
    for k, reg in enumerate(data.get("regions") or []):
        at = f"{where}: regions[{k}]"
        if not isinstance(reg, dict) or set(reg) - {"soil", "polygon", "name"}:
            raise ValueError(f"{at}: a region is {{soil, polygon[, name]}}, got {reg!r}")
        soil = str(reg.get("soil"))
        if soil not in known_soils:
            raise ValueError(f"{at}: soil {soil!r} is not one of config/terrains/ ({', '.join(known_soils)})")
        poly = np.asarray(reg.get("polygon"), dtype=float)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.all(np.isfinite(poly)):
            raise ValueError(f"{at}: polygon must be at least three finite [x, y] vertices")
        regions.append(Region(soil, poly))
    return TerrainMap(default=default, regions=tuple(regions), raster=raster)


def load_terrain_map(path: str, terrains_dir: str) -> tuple[TerrainMap, dict[str, SoilParams]]:
    """Read a map file and the soils it names (``terrains_dir``/<soil>.yaml ``soil:``).
    A raster is ``raster: {image: FILE (beside the map), origin: [x, y], resolution_m,
    legend: {"#rrggbb": soil}}``. ValueError names the file and the key."""
    from pathlib import Path

    import yaml

    from fitorobot_nav.params import from_mapping

    p = Path(path)
    tdir = Path(terrains_dir)
    known = tuple(sorted(f.stem for f in tdir.glob("*.yaml")))
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"terrain map {path}: {exc}") from None
    raster = None
    if isinstance(data, dict) and data.get("raster") is not None:
        raster = _load_raster(data["raster"], p.parent, known, f"terrain map {path}: raster")
    tm = terrain_map_from_mapping(data, known, f"terrain map {path}", raster)
    soils = {}
    for name in tm.soil_names:
        raw = yaml.safe_load((tdir / f"{name}.yaml").read_text(encoding="utf-8")) or {}
        soils[name] = from_mapping(SoilParams, raw.get("soil") or {}, where=f"terrain {name}: soil")
    return tm, soils


def _load_raster(spec: dict, folder: object, known: tuple[str, ...], where: str) -> Raster:  # type: ignore[type-arg]
    from pathlib import Path

    from matplotlib.image import imread

    if not isinstance(spec, dict) or set(spec) - {"image", "origin", "resolution_m", "legend"}:
        raise ValueError(f"{where}: {{image, origin, resolution_m, legend}}, got {spec!r}")
    img = imread(str(Path(str(folder)) / str(spec["image"])))
    rgb = np.round(np.asarray(img)[..., :3] * (255 if np.asarray(img).dtype.kind == "f" else 1)).astype(int)
    legend = spec.get("legend") or {}
    names = []
    cols = []
    for colour, soil in legend.items():
        if soil not in known:
            raise ValueError(f"{where}: legend {colour}: soil {soil!r} is not one of {', '.join(known)}")
        c = str(colour).lstrip("#")
        cols.append([int(c[i:i + 2], 16) for i in (0, 2, 4)])
        names.append(str(soil))
    if not names:
        raise ValueError(f"{where}: the legend names no soil")
    d = ((rgb[:, :, None, :] - np.asarray(cols)[None, None, :, :]) ** 2).sum(-1)
    res = float(spec.get("resolution_m", 0.1))
    if not res > 0:
        raise ValueError(f"{where}: resolution_m must be > 0, got {res}")
    origin = tuple(float(v) for v in spec.get("origin", (0.0, 0.0)))
    return Raster(np.argmin(d, axis=-1).astype(np.int64), tuple(names), (origin[0], origin[1]), res)
