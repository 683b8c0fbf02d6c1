"""Typed params sections of the simulator: ``sites.<site>`` and ``simulate``.

Each dataclass documents its keys; ``validate`` rejects impossible values with a ConfigError that
names the key. The simulator reads ``sensors`` and ``vehicle`` through their one schema
(``terrainrisk.core.sensors``, ``terrainrisk.core.vehicle``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from omegaconf import DictConfig

from terrainrisk.core.config import to_schema
from terrainrisk.core.errors import ConfigError
from terrainrisk.core.ontology import BY_NAME
from terrainrisk.core.sensors import SensorsConfig
from terrainrisk.core.vehicle import VehicleConfig

TERRAIN_CLASSES = ("trail", "gravel", "sand", "hardpack")
OBJECT_CLASSES = ("bush", "tree", "grass", "rock", "log")
BAG_FORMATS = ("rosbag1", "sqlite3", "mcap")


def _need(cond: bool, key: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"params '{key}': {msg}")


# --------------------------------------------------------------------------------------------
# sites.<site>: no defaults, every site preset (conf/site/) spells every key
# --------------------------------------------------------------------------------------------
@dataclass
class WorldConfig:
    length_m: float
    """world extent along the trail (m); 0 = just long enough for drive, horizon and test region"""
    width_m: float
    """world extent across the trail (m)"""
    resolution_m: float
    """heightfield grid spacing (m)"""
    start_margin_m: float
    """world behind the start of the drive (m)"""
    texture_resolution_m: float
    """cell size (m) of the world-coordinate surface class / albedo rasters"""


@dataclass
class TerrainConfig:
    wavelengths_m: list[float]
    """noise octaves: wavelength (m) of each"""
    amplitudes_m: list[float]
    """noise octaves: height amplitude (m) of each"""
    washes: int
    """number of dry washes / ditches crossing the world"""
    wash_depth_m: float
    """depth of the washes (m)"""
    trail_flatten_m: float
    """half-width (m) of the smoothed band along the trail"""
    trail_depth_m: float
    """the trail lies this much below its surroundings (m)"""
    rim_height_m: float
    """hills raised along the world's side edges (hide the world's end)"""
    materials: dict[str, float]
    """off-trail surface class -> weight (trail, gravel, sand, hardpack)"""
    material_scale_m: float
    """size of off-trail material patches (m)"""


@dataclass
class TrailConfig:
    material: str
    """surface class of the trail"""
    width_m: float
    """trail width (m)"""
    curve_amplitude_m: float
    """lateral meander amplitude (m)"""
    curve_wavelength_m: float
    """typical meander wavelength (m)"""
    edge_noise_m: float
    """raggedness of the trail's edge (m)"""
    track_darkening: float
    """relative darkening of the tyre tracks"""


@dataclass
class ObjectConfig:
    density: float
    """instances per 100 m2 where the density map is 1 (off the trail)"""
    trail_density: float
    """instances per 100 m2 on and beside the trail (within 1 m of its edge)"""
    size_m: list[float]
    """min, max size (m): bush/rock diameter, tree/grass height, log length"""
    clearance_m: float
    """smallest distance (m) of off-trail instances from the trail centre line"""
    patchiness: float
    """0 = uniform, 1 = strongly clustered density map"""


@dataclass
class MaterialConfig:
    color: list[float]
    """base albedo RGB (0..255)"""
    variation: float
    """relative brightness variation of the texture / between instances"""
    grain_m: float
    """size of the texture's finest detail (m)"""
    reflectivity: float
    """LiDAR intensity factor (0..1)"""


@dataclass
class SunConfig:
    azimuth_deg: float
    """direction of the sun in the world frame, counter-clockwise from +x (deg)"""
    elevation_deg: float
    """sun elevation (deg)"""
    intensity: float
    """direct light"""
    ambient: float
    """sky ambient light"""
    sky_zenith: list[float]
    """sky colour overhead (RGB)"""
    sky_horizon: list[float]
    """sky colour at the horizon (RGB)"""


@dataclass
class LookConfig:
    noise_sigma: float
    """sensor noise (grey levels, std)"""
    exposure_variation: float
    """slow relative exposure variation"""
    gain: float
    """overall exposure"""


@dataclass
class SiteConfig:
    seed: int
    """seed of the world, the drive and the sensors"""
    world: WorldConfig
    """extent and resolution"""
    terrain: TerrainConfig
    """heightfield and off-trail surfaces"""
    trail: TrailConfig
    """the trail the vehicle drives"""
    objects: dict[str, ObjectConfig]
    """class (bush, tree, grass, rock, log) -> placement"""
    palette: dict[str, MaterialConfig]
    """class -> appearance (every surface and object class used)"""
    sun: SunConfig
    """lighting"""
    look: LookConfig
    """camera response"""
    test_region_m: float
    """length of trail beyond the drive (and its horizon) kept for the test set (m)"""

    def validate(self, name: str | None = None) -> None:
        """Check values; ``name`` is the section's key (sites.<site>). Without it (as
        ``to_schema`` calls it) nothing is checked: the stage calls it with its name."""
        if name is None:
            return
        w, t, tr = self.world, self.terrain, self.trail
        _need(w.width_m >= 20, f"{name}.world.width_m", f"{w.width_m} must be >= 20")
        _need(
            0.1 <= w.resolution_m <= 2.0,
            f"{name}.world.resolution_m",
            f"{w.resolution_m} must be in [0.1, 2]",
        )
        _need(
            0.02 <= w.texture_resolution_m <= 1.0,
            f"{name}.world.texture_resolution_m",
            "must be in [0.02, 1]",
        )
        _need(w.length_m >= 0, f"{name}.world.length_m", "must be >= 0 (0 = automatic)")
        _need(len(t.wavelengths_m) == len(t.amplitudes_m), f"{name}.terrain.amplitudes_m",
              "needs one amplitude per wavelength")  # fmt: skip
        _need(all(x > 0 for x in t.wavelengths_m), f"{name}.terrain.wavelengths_m", "must be > 0")
        _need(tr.material in TERRAIN_CLASSES, f"{name}.trail.material",
              f"'{tr.material}' is not a surface class; known: {', '.join(TERRAIN_CLASSES)}")  # fmt: skip
        _need(tr.width_m > 0, f"{name}.trail.width_m", "must be > 0")
        _need(len(t.materials) > 0, f"{name}.terrain.materials", "needs at least one surface class")
        for k, v in t.materials.items():
            _need(k in TERRAIN_CLASSES, f"{name}.terrain.materials.{k}",
                  f"not a surface class; known: {', '.join(TERRAIN_CLASSES)}")  # fmt: skip
            _need(v >= 0, f"{name}.terrain.materials.{k}", f"weight {v} must be >= 0")
        _need(sum(t.materials.values()) > 0, f"{name}.terrain.materials", "weights sum to 0")
        for k, o in self.objects.items():
            _need(
                k in OBJECT_CLASSES,
                f"{name}.objects.{k}",
                f"not an object class; known: {', '.join(OBJECT_CLASSES)}",
            )
            _need(
                0 <= o.density <= 50,
                f"{name}.objects.{k}.density",
                f"{o.density} out of range [0, 50] per 100 m2",
            )
            _need(0 <= o.trail_density <= 20, f"{name}.objects.{k}.trail_density",
                  f"{o.trail_density} out of range [0, 20] per 100 m2")  # fmt: skip
            _need(len(o.size_m) == 2 and 0 < o.size_m[0] <= o.size_m[1], f"{name}.objects.{k}.size_m",
                  f"{o.size_m} must be [min, max] with 0 < min <= max")  # fmt: skip
            _need(0 <= o.patchiness <= 1, f"{name}.objects.{k}.patchiness", "must be in [0, 1]")
        used = set(t.materials) | {tr.material} | set(self.objects)
        for k in self.palette:
            _need(k in BY_NAME, f"{name}.palette.{k}", f"not a class; known: {', '.join(BY_NAME)}")
        missing = sorted(used - set(self.palette))
        _need(not missing, f"{name}.palette", f"lacks colours for {', '.join(missing)}")
        s = self.sun
        _need(
            0 < s.elevation_deg <= 90,
            f"{name}.sun.elevation_deg",
            f"{s.elevation_deg} must be in (0, 90]",
        )
        _need(self.test_region_m >= 10, f"{name}.test_region_m", "must be >= 10")


# --------------------------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------------------------
@dataclass
class OdometrySimConfig:
    period_s: float = 0.15
    """time between odometry messages (LIO-SAM's mapping cadence)"""
    latency_s: float = 0.05
    """record time - header stamp"""
    drift_m_per_100m: float = 0.4
    """translation drift (m) per 100 m driven"""
    drift_yaw_deg_per_100m: float = 0.3
    """heading drift (deg) per 100 m driven"""
    noise_m: float = 0.01
    """white position noise (m, std per axis)"""
    noise_deg: float = 0.05
    """white rotation noise (deg, std per axis)"""


@dataclass
class LidarSimConfig:
    range_noise_m: float = 0.02
    """range noise (m, std)"""
    dropout_base: float = 0.01
    """probability of a lost return anywhere"""
    dropout_far: float = 0.35
    """added loss probability at max range (quadratic in range)"""
    dropout_grazing: float = 0.5
    """added loss probability at grazing incidence"""
    dust_clumps_per_scan: float = 1.5
    """mean number of dust clumps per scan"""
    dust_points_per_clump: int = 12
    """mean spurious returns per clump"""
    latency_s: float = 0.005
    """record time - end of the sweep"""


@dataclass
class TestsetConfig:
    frames: int = 40
    """labelled images of the test region"""
    lateral_jitter_m: float = 1.0
    """random lateral offset of the test viewpoints from the trail (m)"""
    yaw_jitter_deg: float = 8.0
    """random heading offset of the test viewpoints (deg)"""


@dataclass
class SimulateConfig:
    bag_format: str = "rosbag1"
    """rosbag1 (.bag file), sqlite3 or mcap (ROS2 bag folder)"""
    start_time_s: int = 1700000000
    """epoch second of the first message"""
    duration_s: float = 32.0
    """length of the drive (s)"""
    speed_kmh: float = 30.0
    """mean driving speed"""
    speed_variation: float = 0.08
    """slow relative speed variation"""
    lateral_wander_m: float = 0.3
    """slow lateral wander about the trail's centre line (m)"""
    camera_rate_hz: float = 10.0
    """image rate"""
    image_format: str = "jpeg"
    """jpeg (CompressedImage) or raw (Image rgb8)"""
    jpeg_quality: int = 90
    """JPEG quality"""
    camera_latency_s: float = 0.03
    """record time - header stamp of images"""
    gt_rate_hz: float = 200.0
    """rate of the ground-truth poses"""
    truth_horizon_s: float = 4.0
    """future horizon of the true wheel trajectory (s)"""
    truth_step_s: float = 0.1
    """step between contact points in contacts.parquet (s)"""
    visibility_lift_m: float = 0.1
    """contact points are tested for visibility this far above the ground (m)"""
    hood_height_m: float = 1.0
    """height of the rendered hood in base_link (m); its outline is sensors.camera.hood_polygon"""
    vehicle_color: list[float] = field(default_factory=lambda: [60.0, 62.0, 66.0])
    """hood paint (RGB)"""
    contact_sheet_frames: int = 4
    """frames shown in contact_sheet.png"""
    jobs: int = 1
    """threads rendering camera frames and LiDAR scans ahead of the bag writer (0 or null: one
    per usable core); the outputs are the same bytes for any value (each frame and scan has its
    own seeded noise). open3d's ray casting already runs on every core, so threads only pay where
    the numpy shading leaves cores idle: on 2 cores 2 threads were no faster (0.94x)"""
    odometry: OdometrySimConfig = field(default_factory=OdometrySimConfig)
    """LIO-SAM-like odometry"""
    lidar: LidarSimConfig = field(default_factory=LidarSimConfig)
    """LiDAR imperfections"""
    testset: TestsetConfig = field(default_factory=TestsetConfig)
    """the labelled test region"""

    def validate(self) -> None:
        _need(self.bag_format in BAG_FORMATS, "simulate.bag_format",
              f"'{self.bag_format}' unknown; expected {', '.join(BAG_FORMATS)}")  # fmt: skip
        _need(self.image_format in ("jpeg", "raw"), "simulate.image_format", "expected jpeg or raw")
        _need(self.speed_kmh > 0, "simulate.speed_kmh", f"{self.speed_kmh} must be > 0")
        _need(0 <= self.speed_variation < 0.5, "simulate.speed_variation", "must be in [0, 0.5)")
        _need(self.duration_s > 0, "simulate.duration_s", "must be > 0")
        _need(self.camera_rate_hz > 0, "simulate.camera_rate_hz", "must be > 0")
        _need(self.truth_step_s > 0, "simulate.truth_step_s", "must be > 0")
        _need(0 < self.truth_horizon_s < self.duration_s, "simulate.truth_horizon_s",
              f"{self.truth_horizon_s} must be > 0 and shorter than simulate.duration_s ({self.duration_s})")  # fmt: skip
        _need(self.gt_rate_hz >= 100, "simulate.gt_rate_hz", "must be >= 100")
        _need(1 <= self.jpeg_quality <= 100, "simulate.jpeg_quality", "must be in [1, 100]")
        _need(self.odometry.period_s > 0, "simulate.odometry.period_s", "must be > 0")
        for k in ("drift_m_per_100m", "drift_yaw_deg_per_100m", "noise_m", "noise_deg"):
            _need(getattr(self.odometry, k) >= 0, f"simulate.odometry.{k}", "must be >= 0")
        li = self.lidar
        for k in ("dropout_base", "dropout_far", "dropout_grazing"):
            _need(0 <= getattr(li, k) <= 1, f"simulate.lidar.{k}", "must be in [0, 1]")
        _need(li.range_noise_m >= 0, "simulate.lidar.range_noise_m", "must be >= 0")
        _need(li.dust_clumps_per_scan >= 0, "simulate.lidar.dust_clumps_per_scan", "must be >= 0")
        _need(self.testset.frames >= 1, "simulate.testset.frames", "must be >= 1")
        _need(self.contact_sheet_frames >= 1, "simulate.contact_sheet_frames", "must be >= 1")


def load_config(
    params: DictConfig, site: str
) -> tuple[SiteConfig, SimulateConfig, SensorsConfig, VehicleConfig]:
    """The typed sections the simulator reads: ``sites.<site>``, ``simulate``, ``sensors``, ``vehicle``."""
    sites = params.get("sites") or {}
    if site not in sites:
        raise ConfigError(
            f"unknown site '{site}'; known sites (params 'sites'): {', '.join(sites) or '(none)'}"
        )
    for key in ("simulate", "sensors", "vehicle"):
        if key not in params:
            raise ConfigError(f"params section '{key}' is missing")
    site_cfg = to_schema(params.sites[site], SiteConfig, f"sites.{site}")
    site_cfg.validate(f"sites.{site}")
    sensors = to_schema(params.sensors, SensorsConfig, "sensors")
    sensors.validate_renderable()
    return (site_cfg, to_schema(params.simulate, SimulateConfig, "simulate"), sensors,
            to_schema(params.vehicle, VehicleConfig, "vehicle"))  # fmt: skip
