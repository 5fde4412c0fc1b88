"""Forest scenes: many baked plant assets instanced over a ground, lit by sun and sky (UsdLux).

Layout (the renderer reads exactly this; see the cross-team contracts)::

    /Forest                          Xform, defaultPrim, kind=assembly
    /Forest/Ground                   Mesh over W x D (+ margin), bound material: one quad at
                                     y = 0, or a height-field grid (pipeline/export/terrain.py)
    /Forest/Materials/Ground         UsdPreviewSurface
    /Forest/Plants                   Xform holding one instancer per species:
    /Forest/Plants/<name>            UsdGeomPointInstancer (protoIndices, positions on the
                                     ground, orientations (about +Y), scales)
    /Forest/Plants/<name>/Prototypes/<name>  Xform referencing one asset file (its defaultPrim)
    /Forest/Cameras/Edge             UsdGeomCamera at eye height (1.7 m) over the middle of the
                                     south edge, looking north across the plants (fov 50 deg)
    /Forest/Lights/Sun               UsdLuxDistantLight: intensity, angle 0.53 deg, -Z axis
                                     along the sunlight (from the sun), plantbake:date/time/
                                     latitude/weather
    /Forest/Lights/Sky               UsdLuxDomeLight: inputs:texture:file (HDR lat-long) when an
                                     environment is given, else the same plantbake:* daylight
                                     attributes and plantbake:sky:model = "preetham"

Positions are a seeded Poisson-disk sample (Bridson 2007) of the area, so plants never stand
closer than ``min_spacing``: when it is not given it is derived from the count and the area
(the densest spacing that still yields ``count`` points), and thinned at random to ``count``.
A density map (terrain.density_map) keeps each candidate with its probability first, so plants
thin out where it is dark. Species are drawn per plant with probabilities ``weights``.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.color import LUMA
from pipeline.errors import InputError, SettingsError
from pipeline.export.terrain import density_map, height_field
from pipeline.export.usd_geom import save_layer, unique_ident
from pipeline.load.usd import check_layer_tree, native_stderr_into
from pipeline.paths import inside
from pipeline.daylight import sky_parameters

WEATHERS = ("clear", "hazy", "overcast")
EYE_HEIGHT = 1.7      # metres above the ground of the edge camera
EDGE_FOV_DEG = 50.0
DEFAULT_RELIEF = 6.0  # metres of height range of a 'noise' or image terrain
SUN_ANGLE_DEG = 0.53


@dataclass
class ForestSettings:
    """count: instances; area: (W, D) metres along X and Z, centred on the origin; seed: RNG;
    min_spacing: metres between plants (None = derived from count and area);
    rotation: random rotation about +Y; scale_jitter: scales uniform in [1-j, 1+j];
    date 'YYYY-MM-DD', time 'HH:MM' (local solar), latitude degrees, weather;
    environment: HDR lat-long file for the DomeLight (EXR/HDR), else the analytic sky;
    sun_intensity / sky_intensity: override the weather defaults;
    weights: relative frequency of each asset (species), default equal;
    terrain: 'flat' (default), 'noise' (seeded fractal height field) or a grey image path,
    relief: its height range in metres (default DEFAULT_RELIEF unless flat);
    density: None (uniform), 'noise' (seeded clumps and clearings) or a grey image path.
    """

    count: int = 100
    area: tuple[float, float] = (50.0, 50.0)
    seed: int = 0
    min_spacing: float | None = None
    rotation: bool = True
    scale_jitter: float = 0.15
    date: str = "2026-06-21"
    time: str = "12:00"
    latitude: float = 48.0
    longitude: float | None = None
    weather: str = "clear"
    environment: str | None = None
    sun_intensity: float | None = None
    sky_intensity: float | None = None
    ground_margin: float = 0.1
    ground_color: tuple[float, float, float] = (0.18, 0.15, 0.10)
    weights: tuple[float, ...] | None = None
    terrain: str | None = None
    relief: float | None = None
    density: str | None = None

    def __post_init__(self) -> None:
        if self.weights is not None:
            try:
                wts = tuple(float(x) for x in self.weights)
            except (TypeError, ValueError):
                raise SettingsError(f"weights must be numbers, got {self.weights!r}") from None
            if not wts or not all(math.isfinite(x) and x >= 0 for x in wts) or sum(wts) <= 0:
                raise SettingsError(f"weights must be non-negative with a positive sum, got {self.weights!r}")
            self.weights = wts
        if self.relief is not None and not (math.isfinite(float(self.relief)) and 0 <= float(self.relief) <= 1e4):
            raise SettingsError(f"relief must be in 0..10000 metres, got {self.relief}")
        if isinstance(self.count, bool) or not isinstance(self.count, (int, np.integer)) \
                or not 0 <= self.count <= 10_000_000:
            raise SettingsError(f"count must be an integer in 0..10000000, got {self.count!r}")
        try:
            w, d = (float(x) for x in self.area)
        except (TypeError, ValueError):
            raise SettingsError(f"area must be two numbers W,D, got {self.area!r}") from None
        if not (math.isfinite(w) and math.isfinite(d) and 0 < w <= 1e6 and 0 < d <= 1e6):
            raise SettingsError(f"area must be positive metres (<= 1e6), got {w:g},{d:g}")
        self.area = (w, d)
        if self.min_spacing is not None and not (0 < float(self.min_spacing) < max(w, d)):
            raise SettingsError(f"min_spacing must be in (0, {max(w, d):g}), got {self.min_spacing}")
        if not 0.0 <= float(self.scale_jitter) < 1.0:
            raise SettingsError(f"scale_jitter must be in [0, 1), got {self.scale_jitter}")
        if self.weather not in WEATHERS:
            raise SettingsError(f"unknown weather '{self.weather}' (use {', '.join(WEATHERS)})")
        if not -90.0 <= float(self.latitude) <= 90.0:
            raise SettingsError(f"latitude must be in -90..90, got {self.latitude}")
        _check_time(self.time)
        _check_date(self.date)
        for n in ("sun_intensity", "sky_intensity"):
            v = getattr(self, n)
            if v is not None and not (math.isfinite(float(v)) and float(v) >= 0):
                raise SettingsError(f"{n} must be a non-negative number, got {v}")


def _check_time(t: str) -> None:
    try:
        hh, mm = str(t).split(":")
        ok = 0 <= int(hh) <= 24 and 0 <= int(mm) < 60 and not (int(hh) == 24 and int(mm))
    except ValueError:
        ok = False
    if not ok:
        raise SettingsError(f"time must be 'HH:MM' (00:00..24:00), got {t!r}")


def _check_date(d: str) -> None:
    import datetime

    try:
        datetime.date.fromisoformat(str(d))
    except ValueError:
        raise SettingsError(f"date must be 'YYYY-MM-DD', got {d!r}") from None


# --------------------------------------------------------------------------------------------
# positions


def poisson_disk(width: float, depth: float, radius: float, rng: np.random.Generator,
                 k: int = 30) -> np.ndarray:
    """Bridson's Poisson-disk sampling of [-W/2, W/2] x [-D/2, D/2]: (N, 2) points, every pair
    at least ``radius`` apart. The k candidates around an active point are tested as one numpy
    batch against the points in the grid cells near it (cell = r/sqrt(2), one point per cell)."""
    cell = radius / math.sqrt(2.0)
    gw, gd = max(1, int(math.ceil(width / cell))), max(1, int(math.ceil(depth / cell)))
    grid = np.full((gw + 10, gd + 10), -1, np.int64)  # 5 cells of padding on each side
    cap = int(1.2 * width * depth / (radius * radius)) + 16
    pts = np.zeros((cap, 2))
    n = 0

    def insert(p):
        nonlocal n
        grid[5 + min(int(p[0] / cell), gw - 1), 5 + min(int(p[1] / cell), gd - 1)] = n
        pts[n] = p
        n += 1

    insert(rng.uniform((0, 0), (width, depth)))
    active = [0]
    r2 = radius * radius
    while active:
        j = int(rng.integers(len(active)))
        base = pts[active[j]]
        ang = rng.uniform(0, 2 * math.pi, k)
        rad = radius * np.sqrt(rng.uniform(1.0, 4.0, k))  # uniform area in the annulus [r, 2r]
        cand = base + np.stack([np.cos(ang) * rad, np.sin(ang) * rad], 1)
        ok = (cand[:, 0] >= 0) & (cand[:, 0] < width) & (cand[:, 1] >= 0) & (cand[:, 1] < depth)
        gx, gz = 5 + int(base[0] / cell), 5 + int(base[1] / cell)
        near = grid[gx - 5:gx + 6, gz - 5:gz + 6]  # candidates lie within 2r (< 3 cells) + r
        near = near[near >= 0]
        if near.size:
            d2 = np.sum((cand[:, None, :] - pts[near][None, :, :]) ** 2, axis=2)
            ok &= np.all(d2 >= r2, axis=1)
        hit = np.flatnonzero(ok)
        if hit.size:
            insert(cand[hit[0]])
            active.append(n - 1)
        else:
            active[j] = active[-1]
            active.pop()
    return pts[:n] - np.array([width / 2.0, depth / 2.0])


def scatter(count: int, area: tuple[float, float], seed: int = 0,
            min_spacing: float | None = None, density=None) -> tuple[np.ndarray, float]:
    """(count, 2) well-spaced XZ positions and the spacing used. With no spacing given, start
    at the spacing of a maximal Poisson-disk packing for ``count`` points (Bridson reaches a density of
    ~0.65/r^2) and shrink until there are enough points, then thin at random to ``count``."""
    rng = np.random.default_rng(seed)
    w, d = area
    if count == 0:
        return np.zeros((0, 2)), float(min_spacing or 0.0)
    r = float(min_spacing) if min_spacing else math.sqrt(0.6 * w * d / count)
    if density is not None:  # fewer survive the thinning: start denser
        r *= math.sqrt(max(float(np.mean(density(rng.uniform(-0.5, 0.5, (4096, 2)) * [w, d]))), 0.02))
    for _ in range(40):
        pts = poisson_disk(w, d, r, rng)
        if density is not None:
            pts = pts[rng.uniform(0, 1, len(pts)) < density(pts)]
        if len(pts) >= count:
            pick = rng.choice(len(pts), count, replace=False)
            return pts[np.sort(pick)], r
        if min_spacing:
            raise SettingsError(f"only {len(pts)} plants fit {w:g} x {d:g} m at spacing "
                                f"{r:g} m; asked for {count}")
        r *= 0.85
    raise SettingsError(f"cannot place {count} plants in {w:g} x {d:g} m")


# --------------------------------------------------------------------------------------------
# the scene


def make_forest(asset_paths, out_path: str | Path, settings: ForestSettings | None = None) -> Path:
    """Write a forest scene (layout in the module docstring) to ``out_path`` (.usda/.usdc/.usd)
    and return it. Assets are referenced by paths relative to the scene file."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

    settings = settings or ForestSettings()
    out_path = Path(out_path)
    if out_path.suffix not in (".usda", ".usdc", ".usd"):
        raise SettingsError(f"forest output must end in .usda, .usdc or .usd, got '{out_path.name}'", out_path)
    assets = [Path(p) for p in asset_paths]
    if settings.count > 0 and not assets:
        raise SettingsError("a forest with plants needs at least one asset")
    protos = _prototype_names(assets)
    env = None
    if settings.environment:
        env = Path(settings.environment)
        if not env.is_file():
            raise InputError("environment map not found", env)
        if env.suffix.lower() not in (".exr", ".hdr"):
            raise InputError("environment map must be an .exr or .hdr lat-long image", env)

    hw = settings.area[0] * (0.5 + settings.ground_margin)
    hd = settings.area[1] * (0.5 + settings.ground_margin)
    flat = settings.terrain in (None, "", "flat")
    relief = 0.0 if flat else float(DEFAULT_RELIEF if settings.relief is None else settings.relief)
    terrain = height_field(settings.terrain, relief, (hw, hd), settings.seed)
    dens = density_map(settings.density, (settings.area[0] / 2, settings.area[1] / 2), settings.seed)
    xz, spacing = scatter(settings.count, settings.area, settings.seed, settings.min_spacing, dens)
    rng = np.random.default_rng([settings.seed, 1])
    n = len(xz)
    if settings.weights is not None and len(settings.weights) != len(assets):
        raise SettingsError(f"{len(settings.weights)} weights for {len(assets)} assets")
    if settings.weights is None:
        proto_idx = rng.integers(0, max(len(assets), 1), n).astype(np.int32)
    else:
        wts = np.asarray(settings.weights) / sum(settings.weights)
        proto_idx = rng.choice(len(assets), n, p=wts).astype(np.int32)
    theta = rng.uniform(0.0, 2 * math.pi, n) if settings.rotation else np.zeros(n)
    j = float(settings.scale_jitter)
    s = rng.uniform(1.0 - j, 1.0 + j, n)

    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.stem}.tmp{os.getpid()}{out_path.suffix}")
    layer = Sdf.Layer.CreateNew(str(tmp))
    stage = Usd.Stage.Open(layer)
    try:
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        root = UsdGeom.Xform.Define(stage, "/Forest")
        stage.SetDefaultPrim(root.GetPrim())
        Usd.ModelAPI(root).SetKind("assembly")
        _custom(root.GetPrim(), "plantbake:seed", Sdf.ValueTypeNames.Int, int(settings.seed))
        _custom(root.GetPrim(), "plantbake:minSpacing", Sdf.ValueTypeNames.Double, float(spacing))
        _custom(root.GetPrim(), "plantbake:area", Sdf.ValueTypeNames.Double2, Gf.Vec2d(*settings.area))

        # ground
        UsdGeom.Scope.Define(stage, "/Forest/Materials")
        gmat = UsdShade.Material.Define(stage, "/Forest/Materials/Ground")
        surf = UsdShade.Shader.Define(stage, "/Forest/Materials/Ground/Surface")
        surf.CreateIdAttr("UsdPreviewSurface")
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*settings.ground_color))
        surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
        gmat.CreateSurfaceOutput().ConnectToSource(surf.CreateOutput("surface", Sdf.ValueTypeNames.Token))
        ground = UsdGeom.Mesh.Define(stage, "/Forest/Ground")
        gp, quads = terrain.mesh()
        ground.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(gp))
        ground.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(quads), 4, np.int32)))
        ground.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.reshape(-1).astype(np.int32)))
        ground.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        ground.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([gp.min(0), gp.max(0)])))
        UsdShade.MaterialBindingAPI.Apply(ground.GetPrim()).Bind(gmat)
        if not flat:
            _custom(ground.GetPrim(), "plantbake:terrain", Sdf.ValueTypeNames.String, str(settings.terrain))
            _custom(ground.GetPrim(), "plantbake:relief", Sdf.ValueTypeNames.Double, relief)

        # plants: one instancer per species, standing on the ground
        pos = np.zeros((n, 3), np.float32)
        pos[:, 0], pos[:, 2] = xz[:, 0], xz[:, 1]
        pos[:, 1] = terrain.height_at(xz) if n else 0.0
        quats = [Gf.Quath(float(math.cos(t / 2)), Gf.Vec3h(0.0, float(math.sin(t / 2)), 0.0)) for t in theta]
        scales = np.repeat(s[:, None], 3, 1).astype(np.float32)
        UsdGeom.Xform.Define(stage, "/Forest/Plants")
        for k, (name, asset) in enumerate(zip(protos, assets)):
            sel = np.nonzero(proto_idx == k)[0]
            inst = UsdGeom.PointInstancer.Define(stage, f"/Forest/Plants/{name}")
            UsdGeom.Scope.Define(stage, f"/Forest/Plants/{name}/Prototypes")
            proto = UsdGeom.Xform.Define(stage, f"/Forest/Plants/{name}/Prototypes/{name}")
            rel = os.path.relpath(asset.resolve(), out_path.resolve().parent)
            proto.GetPrim().GetReferences().AddReference(Path(rel).as_posix())
            inst.CreatePrototypesRel().SetTargets([proto.GetPath()])
            inst.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(len(sel), np.int32)))
            inst.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(pos[sel]))
            inst.CreateOrientationsAttr(Vt.QuathArray([quats[i] for i in sel]))
            inst.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(scales[sel]))

        _edge_camera(stage, settings, terrain)
        _lights(stage, settings, env, out_path)
        save_layer(layer, out_path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise
    os.replace(tmp, out_path)
    return out_path


def _edge_camera(stage, settings: ForestSettings, terrain) -> None:
    """The view people draw forests from: standing at the edge, looking across."""
    from pxr import Gf, UsdGeom

    w, d = settings.area
    ground = lambda x, z: float(terrain.height_at(np.array([[x, z]]))[0])  # noqa: E731
    eye = np.array([0.0, ground(0.0, d / 2) + EYE_HEIGHT, d / 2 * (1 + settings.ground_margin)])
    target = np.array([0.0, ground(0.0, -d * 0.2) + EYE_HEIGHT * 0.5, -d * 0.2])
    f = (target - eye) / np.linalg.norm(target - eye)
    r = np.cross(f, [0.0, 1.0, 0.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, u, -f, eye  # camera looks along its -Z
    UsdGeom.Scope.Define(stage, "/Forest/Cameras")
    cam = UsdGeom.Camera.Define(stage, "/Forest/Cameras/Edge")
    cam.AddTransformOp().Set(Gf.Matrix4d(m.T.tolist()))  # Gf is row-vector: transpose
    vert_aperture = 20.955  # mm, the USD default; focal length for a 50 degree vertical fov
    cam.CreateVerticalApertureAttr(vert_aperture)
    cam.CreateHorizontalApertureAttr(vert_aperture * 16 / 9)
    cam.CreateFocalLengthAttr(vert_aperture / (2 * math.tan(math.radians(EDGE_FOV_DEG) / 2)))
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, float(2.5 * max(w, d) + 10)))


def _prototype_names(assets: list[Path]) -> list[str]:
    from pxr import Sdf, Tf

    names: list[str] = []
    used: set[str] = set()  # unique_ident fills it
    for a in assets:
        if not a.is_file():
            raise InputError("asset not found", a)
        check_layer_tree(a)  # its layers inside its folder, regular files, no cycle
        try:
            layer = Sdf.Layer.FindOrOpen(str(a))
        except Tf.ErrorException:
            layer = None
        if layer is None:
            raise InputError("not a readable USD layer", a)
        if not layer.defaultPrim:
            raise InputError("asset has no defaultPrim to reference", a)
        spec = layer.GetPrimAtPath(Sdf.Path.absoluteRootPath.AppendChild(layer.defaultPrim))
        if spec is None or "plantbake" not in dict(spec.assetInfo or {}):
            raise InputError("not a plantbake asset (assetInfo has no 'plantbake' entry)", a)
        _check_asset_files(a)
        names.append(unique_ident(layer.defaultPrim or a.stem, used, prefix=""))
    return names


def _check_asset_files(asset: Path) -> None:
    """Every file the asset's layers name (payload, textures, SH atlases) exists inside the
    asset's folder: a forest of assets with missing textures is refused, not written."""
    from pxr import Sdf, UsdUtils

    folder = asset.resolve().parent
    with native_stderr_into([]):  # USD's own warning about the missing file: the error says it
        _, files, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(asset)))
    for u in unresolved:
        raise InputError(f"asset file {Path(u).name!r} is missing", asset)
    for f in files:
        if not Path(f).is_file():
            raise InputError(f"asset file {Path(f).name!r} is missing", asset)
        if not inside(Path(f), folder):
            raise InputError(f"asset file {f!r} lies outside the asset folder; refused", asset)


def _custom(prim, name, type_name, value):
    prim.CreateAttribute(name, type_name, custom=True).Set(value)


def _lights(stage, settings: ForestSettings, env: Path | None, out_path: Path) -> None:
    """Sun (DistantLight) and sky (DomeLight) from pipeline.daylight. Intensities are
    photometric like the daylight model: the sun's intensity is its illuminance in klux
    perpendicular to its rays (colour = its normalised linear RGB), the dome's a scale on the
    model's (or the texture's) radiance."""
    from pxr import Gf, Sdf, UsdGeom, UsdLux

    UsdGeom.Scope.Define(stage, "/Forest/Lights")
    params = sky_parameters(date=settings.date, time=settings.time, latitude=settings.latitude,
                            longitude=settings.longitude, weather=settings.weather)
    d = np.asarray(params.sun_direction, np.float64)
    rgb = np.asarray(params.sun_irradiance, np.float64)
    lum = float(rgb @ LUMA)
    sun = UsdLux.DistantLight.Define(stage, "/Forest/Lights/Sun")
    sun.CreateIntensityAttr(float(settings.sun_intensity if settings.sun_intensity is not None else lum))
    if lum > 0:
        sun.CreateColorAttr(Gf.Vec3f(*(rgb / lum).tolist()))
    sun.CreateAngleAttr(SUN_ANGLE_DEG)
    # the light shines along its local -Z: rotate +Z onto the direction to the sun
    q = Gf.Rotation(Gf.Vec3d(0, 0, 1), Gf.Vec3d(*d.tolist())).GetQuat()
    UsdGeom.Xformable(sun).AddOrientOp(UsdGeom.XformOp.PrecisionFloat).Set(Gf.Quatf(q))
    _daylight_attrs(sun.GetPrim(), settings)
    _custom(sun.GetPrim(), "plantbake:sunDirection", Sdf.ValueTypeNames.Double3, Gf.Vec3d(*d.tolist()))
    _custom(sun.GetPrim(), "plantbake:units", Sdf.ValueTypeNames.String, "klux")

    sky = UsdLux.DomeLight.Define(stage, "/Forest/Lights/Sky")
    sky.CreateIntensityAttr(float(settings.sky_intensity if settings.sky_intensity is not None else 1.0))
    if env is not None:
        rel = os.path.relpath(env.resolve(), out_path.resolve().parent)
        sky.CreateTextureFileAttr(Sdf.AssetPath(Path(rel).as_posix()))
        sky.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    else:
        _daylight_attrs(sky.GetPrim(), settings)
        # 'preetham' for clear/hazy; the daylight model uses the CIE overcast sky for overcast
        _custom(sky.GetPrim(), "plantbake:sky:model", Sdf.ValueTypeNames.String, params.model)
        _custom(sky.GetPrim(), "plantbake:sky:turbidity", Sdf.ValueTypeNames.Double, float(params.turbidity))
        _custom(sky.GetPrim(), "plantbake:sky:skyScale", Sdf.ValueTypeNames.Double, float(params.sky_scale))
        _custom(sky.GetPrim(), "plantbake:units", Sdf.ValueTypeNames.String, "kcd/m^2")


def _daylight_attrs(prim, settings: ForestSettings) -> None:
    from pxr import Sdf

    _custom(prim, "plantbake:date", Sdf.ValueTypeNames.String, str(settings.date))
    _custom(prim, "plantbake:time", Sdf.ValueTypeNames.String, str(settings.time))
    _custom(prim, "plantbake:latitude", Sdf.ValueTypeNames.Double, float(settings.latitude))
    if settings.longitude is not None:
        _custom(prim, "plantbake:longitude", Sdf.ValueTypeNames.Double, float(settings.longitude))
    _custom(prim, "plantbake:weather", Sdf.ValueTypeNames.String, settings.weather)
