"""The mission: one pydantic model for everything a run is made of.

Processes get their own part of it through small factories, never the whole tree.
Loading, overrides and the one-line errors are in ``loading``.
"""

from __future__ import annotations

import math
import typing
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from uwmap.common.errors import MissionError


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class SceneConfig(_Section):
    """The sea floor the robots fly over; world frame = this image's pixel grid."""

    kind: Literal["generated", "file"] = "generated"
    path: str | None = Field(None, description="PNG, JPEG or TIFF when kind = 'file'")
    width_px: int = Field(4416, ge=256, le=32768)
    height_px: int = Field(3312, ge=256, le=32768)
    seed: int = Field(0, ge=0)
    cache_dir: str | None = Field(None, description="default: $XDG_CACHE_HOME/uwmap")
    paths_fit_from_px: tuple[int, int] | None = Field(
        None,
        description="the scene size (width, height) the paths are written for; on a scene "
        "of another size (a photo) they are fitted to it: positions and pattern sizes "
        "scaled inside a frame's margin, speeds kept, frames cut to what a shorter path "
        "holds. None: the paths are used as written",
    )

    @model_validator(mode="after")
    def _file_needs_path(self) -> SceneConfig:
        if self.kind == "file" and not self.path:
            raise ValueError("scene.path is required when scene.kind = 'file'")
        return self


Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
PathKind = Literal["waypoints", "lawnmower", "loop", "figure_eight", "spiral"]


class PathConfig(_Section):
    """A robot's pre-programmed path; heading follows the direction of travel.

    Positions and sizes are in scene pixels (``*_px``) or in fractions of the scene's width
    and height (``waypoints``, ``center``, ``size``: 0.5 is the middle), which fit any
    photo as they are; one way or the other for each, not both."""

    kind: PathKind = "waypoints"
    waypoints_px: list[tuple[float, float]] = Field(default_factory=list)
    center_px: tuple[float, float] | None = None
    size_px: tuple[float, float] | None = Field(
        None, description="width and height of a generated pattern"
    )
    waypoints: list[tuple[Fraction, Fraction]] = Field(
        default_factory=list, description="waypoints in fractions of the scene"
    )
    center: tuple[Fraction, Fraction] | None = Field(None, description="fractions of the scene")
    size: tuple[Fraction, Fraction] | None = Field(
        None, description="pattern width and height in fractions of the scene's"
    )
    lanes: int = Field(4, ge=1, le=1000, description="lawnmower lanes")
    turns: float = Field(2.0, gt=0, le=100, description="spiral turns")
    laps: int = Field(1, ge=1, le=100, description="loop and figure-eight laps")
    rotation_rad: float = Field(0.0, ge=-7.0, le=7.0, description="pattern rotation")
    speed_px_per_step: float = Field(30.68, gt=0, le=10000)
    start_step: int = Field(0, ge=0)
    frames: int | None = Field(None, ge=1, description="default: as many as the path holds")
    altitude: float = Field(
        1.0, ge=0.5, le=2.0, description="footprint scale relative to the nominal altitude"
    )

    @model_validator(mode="after")
    def _pattern_complete(self) -> PathConfig:
        for px, frac in (
            ("waypoints_px", "waypoints"),
            ("center_px", "center"),
            ("size_px", "size"),
        ):
            if getattr(self, px) and getattr(self, frac):
                raise ValueError(f"give {px} or {frac} (fractions of the scene), not both")
        waypoints = len(self.waypoints_px) + len(self.waypoints)
        if self.kind == "waypoints" and waypoints < 2:
            raise ValueError("a 'waypoints' path needs at least 2 waypoints_px (or waypoints)")
        centre = self.center_px is not None or self.center is not None
        size = self.size_px is not None or self.size is not None
        if self.kind != "waypoints" and not (centre and size):
            raise ValueError(f"a '{self.kind}' path needs center_px and size_px (or center, size)")
        return self

    def in_pixels(self, scene_size_px: tuple[int, int]) -> PathConfig:
        """This path with its fractions of the scene turned into pixels of one that size."""
        if not (self.waypoints or self.center or self.size):
            return self
        w, h = scene_size_px
        changes: dict = {"waypoints": [], "center": None, "size": None}
        if self.waypoints:
            changes["waypoints_px"] = [(fx * w, fy * h) for fx, fy in self.waypoints]
        if self.center is not None:
            changes["center_px"] = (self.center[0] * w, self.center[1] * h)
        if self.size is not None:
            changes["size_px"] = (self.size[0] * w, self.size[1] * h)
        return self.model_copy(update=changes)


class RobotConfig(_Section):
    id: int = Field(ge=1, le=65535)
    path: PathConfig


class VehicleConfig(_Section):
    """The vehicle that carries the camera: its nominal altitude, the camera's opening
    angle, how it wanders off its plan, and what it knows of its altitude and heading.
    Each wander is an AR(1) (Ornstein-Uhlenbeck) process of the given std and correlation
    time, seeded per robot, starting at zero on the robot's first frame (its known start);
    every std is 0 by default, which flies the path exactly as planned."""

    altitude_m: float = Field(3.35, gt=0, le=1000, description="nominal altitude (the paper's)")
    opening_deg: float = Field(
        60.0, gt=1, lt=170, description="the camera's full opening angle across the frame"
    )
    altitude_std_m: float = Field(0.0, ge=0, le=10, description="altitude-hold error, std")
    altitude_tau_steps: float = Field(30.0, ge=0, le=1e5, description="its correlation time")
    roll_std_deg: float = Field(0.0, ge=0, le=20)
    pitch_std_deg: float = Field(0.0, ge=0, le=20)
    attitude_tau_steps: float = Field(5.0, ge=0, le=1e5, description="of roll and pitch")
    heading_std_deg: float = Field(0.0, ge=0, le=90, description="heading wander off the track")
    heading_tau_steps: float = Field(20.0, ge=0, le=1e5)
    speed_std: float = Field(
        0.0, ge=0, le=0.5, description="relative std of the speed along the track"
    )
    speed_tau_steps: float = Field(20.0, ge=0, le=1e5)
    dvl_altitude_std: float = Field(
        0.0, ge=0, le=0.5, description="relative std of the DVL's altitude reading per frame"
    )
    compass_std_deg: float | None = Field(
        None, ge=0, le=90, description="compass noise per frame; None: no compass"
    )
    compass_bias_deg: float = Field(0.0, ge=-180, le=180, description="a fixed compass offset")
    seed: int = Field(0, ge=0)


class LampConfig(_Section):
    """A lamp on the vehicle (Jaffe 1990): irradiance I * BP(angle off its axis) / R^2 with
    its axis along the camera's, attenuated over lamp -> floor -> camera."""

    position_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0),
        description="from the camera in the vehicle frame: forward, starboard, down",
    )
    power: float = Field(1.0, gt=0, le=1e6, description="relative to the other lamps")
    beam: Literal["cos_power", "gaussian"] = "cos_power"
    beam_exponent: float = Field(2.0, ge=0, le=500, description="cos_power: BP = cos^k")
    beam_sigma_deg: float = Field(
        30.0, gt=0, le=90, description="gaussian: BP = exp(-angle^2 / (2 sigma^2))"
    )

    @model_validator(mode="after")
    def _in_reach(self) -> LampConfig:
        if max(abs(v) for v in self.position_m) > 20:
            raise ValueError("a lamp must be within 20 m of the camera")
        return self


# Beam attenuation c and scattering b (1/m) near 540 nm, the grey camera's band: c from
# Williamson & Hollins 2022 (Jerlov water types); b at IB and 5C from the same; between them
# b = c - a with the absorption a interpolated between those two ends (our estimate).
JERLOV_540NM: dict[str, tuple[float, float]] = {
    "IB": (0.18, 0.12),
    "II": (0.24, 0.17),
    "III": (0.37, 0.28),
    "1C": (0.53, 0.43),
    "3C": (0.77, 0.65),
    "5C": (1.36, 1.20),
}
JerlovType = Literal["IB", "II", "III", "1C", "3C", "5C"]


class WaterConfig(_Section):
    """The water between the lamps, the floor and the camera (needs a lamp)."""

    jerlov: JerlovType | None = Field(None, description="water type; or give c_per_m, b_per_m")
    c_per_m: float | None = Field(None, ge=0, le=20, description="beam attenuation")
    b_per_m: float | None = Field(None, ge=0, le=20, description="scattering")
    backscatter: float = Field(
        1.0, ge=0, le=100, description="scale of the single-scattering veil; 0: none"
    )
    phase_g: float = Field(
        0.924, ge=0, lt=1, description="Henyey-Greenstein asymmetry of the veil's scattering"
    )
    forward_scatter_px: float = Field(
        0.5, ge=0, le=20, description="blur sigma in frame px per unit of b x range; 0: none"
    )

    @model_validator(mode="after")
    def _coefficients_known(self) -> WaterConfig:
        if self.jerlov is None and (self.c_per_m is None or self.b_per_m is None):
            raise ValueError("camera.water needs jerlov, or both c_per_m and b_per_m")
        c, b = self.coefficients
        if b > c:
            raise ValueError(f"scattering b = {b} cannot exceed attenuation c = {c}")
        return self

    @property
    def coefficients(self) -> tuple[float, float]:
        """(c, b) in 1/m: the explicit values where given, else the Jerlov type's."""
        c, b = JERLOV_540NM[self.jerlov] if self.jerlov is not None else (0.0, 0.0)
        return (
            self.c_per_m if self.c_per_m is not None else c,
            self.b_per_m if self.b_per_m is not None else b,
        )


class SnowConfig(_Section):
    """Marine snow: particles near the camera lit by the lamps, out of focus (needs a lamp)."""

    per_frame: float = Field(3.0, ge=0, le=1000, description="Poisson mean of flakes a frame")
    radius_px: tuple[float, float] = Field((1.0, 3.0), description="blur disc radius, range")
    distance_m: tuple[float, float] = Field((0.3, 1.5), description="from the camera, range")
    albedo: float = Field(0.02, gt=0, le=1, description="of a flake, as a floor's is 1 at white")

    @model_validator(mode="after")
    def _ranges(self) -> SnowConfig:
        for name in ("radius_px", "distance_m"):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"{name} must be a range 0 < low <= high, got {low}, {high}")
        if self.radius_px[1] > 32 or self.distance_m[1] > 20:
            raise ValueError("snow flakes are at most 32 px wide and 20 m away")
        return self


class SensorConfig(_Section):
    """Photo-electrons, shot noise, read noise, the gain; 8-bit output with clipping."""

    white_e: float = Field(
        4000.0,
        gt=0,
        le=1e7,
        description="electrons from a white floor at the frame centre at nominal altitude, "
        "at the fixed exposure: the light level",
    )
    full_well_e: float = Field(10000.0, gt=0, le=1e7, description="a pixel saturates here")
    read_noise_e: float = Field(3.0, ge=0, le=1000)
    gain_e_per_dn: float | None = Field(
        None, gt=0, le=1e6, description="at the fixed exposure; default white_e / 255"
    )


class AutoExposureConfig(_Section):
    """A gain that follows the frames' mean towards a target, one step behind."""

    target_dn: float = Field(110.0, gt=1, lt=255)
    rate: float = Field(0.5, gt=0, le=1, description="share of the log error corrected a frame")
    min_gain: float = Field(0.1, gt=0, le=1, description="relative to the fixed exposure")
    max_gain: float = Field(10.0, ge=1, le=1000)


class CameraConfig(_Section):
    """The downward camera; each imperfection can be switched off with 0. The realistic
    options (lamps, water, snow, sensor, auto-exposure, lens fall-off, motion blur) are
    all off by default; docs/world.md describes them."""

    frame_px: int = Field(128, ge=32, le=1024)
    noise_std_dn: float = Field(2.0, ge=0, le=64, description="sensor noise, grey levels")
    blur_sigma_px: float = Field(0.5, ge=0, le=8)
    vignetting: float = Field(0.25, ge=0, le=0.9, description="relative fall-off at corners")
    light_gradient: float = Field(0.1, ge=0, le=0.9, description="uneven light across frame")
    seed: int = Field(0, ge=0)
    lamps: list[LampConfig] = Field(
        default_factory=list, max_length=8, description="none: the floor evenly lit"
    )
    lens_cos4: bool = Field(False, description="the lens's cos^4 fall-off off its axis")
    exposure_ms: float = Field(
        0.0, ge=0, le=1000, description="exposure time: blur along the track; 0: none"
    )
    water: WaterConfig | None = None
    snow: SnowConfig | None = None
    sensor: SensorConfig | None = None
    auto_exposure: AutoExposureConfig | None = None

    @model_validator(mode="after")
    def _lit(self) -> CameraConfig:
        for name in ("water", "snow"):
            if getattr(self, name) is not None and not self.lamps:
                raise ValueError(f"camera.{name} needs at least one camera.lamps (its light)")
        return self


class LossConfig(_Section):
    model: Literal["none", "bernoulli", "gilbert_elliott"] = "none"
    probability: float = Field(0.0, ge=0, le=1, description="bernoulli loss per fragment")
    good_to_bad: float = Field(0.01, ge=0, le=1)
    bad_to_good: float = Field(0.3, ge=0, le=1)
    loss_good: float = Field(0.0, ge=0, le=1)
    loss_bad: float = Field(0.5, ge=0, le=1)


class OutageConfig(_Section):
    robots: tuple[int, int] | None = Field(None, description="channel's two robots; all if unset")
    start_s: float = Field(ge=0)
    end_s: float = Field(ge=0)

    @model_validator(mode="after")
    def _ordered(self) -> OutageConfig:
        if self.end_s <= self.start_s:
            raise ValueError("an outage must end after it starts")
        return self


class LinkConfig(_Section):
    """The acoustic channel that the link shaper imposes."""

    rate_bps: float = Field(4800.0, gt=0, le=1e9)
    topology: Literal["mesh", "hub", "shared"] = "mesh"
    hub_robot: int | None = Field(None, description="relay robot of the hub topology")
    duplex: Literal["half", "full"] = "half"
    unlimited: bool = Field(False, description="deliver at once, still accounting every byte")
    frame_bytes: int = Field(256, ge=16, le=65536, description="modem frame; larger is fragmented")
    frame_overhead_bytes: int = Field(0, ge=0, le=1024)
    queue_limit_bytes: int = Field(16384, ge=64)
    drop_policy: Literal["tail", "oldest"] = "tail"
    mac: Literal["none", "tdma"] = Field(
        "none",
        description="who may send when on a half-duplex channel: none (the channel serves "
        "its robots' frames in turn, as a perfect arbiter), or tdma (slots of tdma_slot_s "
        "in robot-id order; a robot sends only in its own slot, less tdma_guard_s at its "
        "end, and a frame only if it ends within the slot)",
    )
    tdma_slot_s: float | None = Field(
        None, gt=0, le=3600, description="TDMA slot; default: one modem frame's airtime + guard"
    )
    tdma_guard_s: float = Field(
        0.0, ge=0, le=600, description="TDMA: silence at each slot's end (propagation)"
    )
    loss: LossConfig = Field(default_factory=LossConfig)
    outages: list[OutageConfig] = Field(default_factory=list)
    propagation_delay: bool = False
    sound_speed_m_per_s: float = Field(1500.0, gt=0)
    metres_per_px: float = Field(0.01, gt=0)
    authenticate: bool = Field(
        False,
        description="every payload on the acoustic link ends in a 4-byte HMAC-SHA256 with "
        "the team key; the agents refuse one that does not (forged), and a replayed one "
        "changes nothing",
    )
    team_key_file: str | None = Field(
        None,
        description="the team key (a file of at least 16 bytes, kept secret) when "
        "authenticate is on; uwmap run makes one in the run folder if none is given",
    )
    seed: int = Field(0, ge=0)

    @property
    def frame_airtime_s(self) -> float:
        """Seconds one full modem frame holds the line."""
        return (self.frame_bytes + self.frame_overhead_bytes) * 8.0 / self.rate_bps

    @property
    def slot_s(self) -> float:
        """The TDMA slot in use (``tdma_slot_s``, or one frame's airtime plus the guard)."""
        if self.tdma_slot_s is not None:
            return self.tdma_slot_s
        return self.frame_airtime_s + self.tdma_guard_s

    @model_validator(mode="after")
    def _queue_holds_a_frame(self) -> LinkConfig:
        # an agent's message fills a modem frame: a smaller queue refuses it every time
        if self.queue_limit_bytes < self.frame_bytes:
            raise ValueError(
                f"link.queue_limit_bytes {self.queue_limit_bytes} must hold one modem frame "
                f"(link.frame_bytes {self.frame_bytes})"
            )
        return self

    @model_validator(mode="after")
    def _tdma_fits(self) -> LinkConfig:
        if self.mac != "tdma":
            return self
        if self.duplex != "half":
            raise ValueError("link.mac = 'tdma' needs link.duplex = 'half'")
        window_bytes = (self.slot_s - self.tdma_guard_s) * self.rate_bps / 8.0
        # counted in whole bytes as the schedule does (1e-6: float noise of a default slot)
        if math.floor(window_bytes + 1e-6) < self.frame_bytes + self.frame_overhead_bytes:
            raise ValueError(
                f"link.tdma_slot_s {self.slot_s:g} s less the guard {self.tdma_guard_s:g} s "
                f"must hold one modem frame ({self.frame_airtime_s:.4g} s at "
                f"{self.rate_bps:g} bit/s)"
            )
        return self


MAX_COUNT = 10_000  # of vertices or steps, for the settings counted in them


def _check_count(name: str, value: int | str, lowest: int, unit: str = "vertices") -> None:
    """A setting that is a count (of ``unit``) or ``auto``: in range, or a ValueError naming
    it."""
    if value != "auto" and not lowest <= int(value) <= MAX_COUNT:
        raise ValueError(f"{name} {value}: a count of {unit}, {lowest} to {MAX_COUNT}")


StrategyName = Literal["none", "full", "multi", "gain"]
STRATEGY_NAMES: tuple[str, ...] = typing.get_args(StrategyName)


class StrategyConfig(_Section):
    """What each robot sends its peers."""

    name: StrategyName = "multi"
    d_max_px: float = Field(128.0, gt=0, description="Algorithm 1: only nearer images are sent")
    jpeg_quality: int = Field(30, ge=1, le=100)
    update_encoding: Literal["reference", "compact", "auto"] = Field(
        "auto",
        description="Updates as the seed paper sends them (reference, ~92 B), compact "
        "(34-38 B), or auto: reference at 4800 bit/s and more, compact on slower links",
    )
    image_size: Literal["full", "half", "auto"] = Field(
        "auto",
        description="images at the frame's size, at half its sides (a third of the bytes; "
        "the receiver enlarges them for registration), or auto: half below 1200 bit/s",
    )
    half_image_quality: int = Field(50, ge=1, le=100, description="JPEG quality of half images")
    corrections: Literal["on", "off", "auto"] = Field(
        "auto",
        description="while a peer's link does not keep up, bring its copy of the own "
        "trajectory up to date with a fifth of the link at most: an anchor (the own estimate "
        "of a vertex it holds that moved far since it was told, 35 B) or a revision (a told "
        "segment with the own estimate now for its mean, 39-43 B); auto: off (they cost more "
        "images than they mend since the headings are pooled and images go once)",
    )
    chain_every: int | Literal["auto"] = Field(
        "auto",
        description="peers are told the own trajectory at every this-many-th vertex (and "
        "at each vertex an edge or an image names), the own loops then carried in the told "
        "poses instead of sent; what a peer holds of each robot grows with these keys, not "
        "with every frame; auto: 1 for teams of up to 8 robots, 4 for larger ones",
    )
    image_encoding: Literal["full", "lean"] = Field(
        "lean",
        description="images as whole JPEG files (full), or without the JPEG header that the "
        "receiver rebuilds from the frame size and quality (lean: 330 B less per image)",
    )

    @model_validator(mode="after")
    def _chain_every_counts(self) -> StrategyConfig:
        _check_count("chain_every", self.chain_every, lowest=1)
        return self


class RegistrationConfig(_Section):
    """How each agent treats its frames, registers them and solves its graph."""

    condition_frames: bool = Field(
        True,
        description="learn the camera's fixed light pattern (lamps, vignetting, veil) from "
        "the own frames and flatten each frame by it, and fill what is not the floor "
        "(marine snow, saturation) from its surroundings, before registration; the "
        "conditioned frame is also what the peers receive",
    )
    min_ncc: float | None = Field(
        None,
        ge=0.3,
        le=0.99,
        description="the correlation a registration without a motion prior (loops, other "
        "robots' images) must reach to be trusted; None: the registration's calibrated "
        "0.73. Conditioned frames of a noisy camera correlate less when right and far "
        "less when wrong (`bench/registration.py --only-realistic` prints both)",
    )
    covariance_scale: float = Field(
        1.0,
        gt=0,
        le=1e4,
        description="registration covariances are multiplied by this: the calibration of a "
        "camera in its water, measured on its own frames (`bench/registration.py "
        "--only-realistic` prints the NEES a value gives)",
    )
    peer_covariance_scale: float = Field(
        1.0,
        gt=0,
        le=1e4,
        description="the covariance of a registration against another robot's image (an "
        "inter-robot edge) is multiplied by this as well: that image crossed the link as "
        "a JPEG, and its edges may know their error less well than the own loops "
        "(`bench/edge_nees.py` prints both kinds' NEES)",
    )
    tie_spacing: int | Literal["auto"] = Field(
        "auto",
        description="an own frame and a peer image are not registered when an inter-robot "
        "edge the graph holds already joins the two robots closer than this many vertices "
        "to both (the odometry carries that tie on); 0 registers every pair that may overlap; "
        "auto: 0 for teams of up to 8 robots, 12 for larger ones",
    )
    peer_rotation_search: bool | Literal["auto"] = Field(
        "auto",
        description="another robot's image whose registration failed from the headings' "
        "guess and from the spectral start is tried at every rotation (the search finds "
        "edges a compass or heading error hides, at a fifth of a large team's agent step); "
        "auto: on for teams of up to 8 robots, off for larger ones",
    )
    solve_every: int | Literal["auto"] = Field(
        "auto",
        description="the graph is solved (one iSAM2 update with the loop and inter-robot "
        "edges gated since the last) every this many steps, and every step once the "
        "frames end; in between, new vertices are placed where their edges put them; "
        "auto: 1 for teams of up to 8 robots, 4 for larger ones, whose every update "
        "re-eliminates hundreds of variables",
    )

    @model_validator(mode="after")
    def _counts_in_range(self) -> RegistrationConfig:
        _check_count("tie_spacing", self.tie_spacing, lowest=0)
        _check_count("solve_every", self.solve_every, lowest=1, unit="steps")
        return self


# In lockstep each wait sits behind the one before it (the shaper waits for the agents, the
# agents for the shaper's report, the source for the agents' done reports), so the later
# ones must be the longer: otherwise two give up at once and a step's deliveries slip.
AGENT_WAIT_FACTOR = 2.0
SOURCE_WAIT_FACTOR = 3.0


class ClockConfig(_Section):
    mode: Literal["lockstep", "realtime"] = "lockstep"
    team: Literal["fixed", "open"] = Field(
        "fixed",
        description="fixed: the clock starts when every agent is up; open: it starts with "
        "the agents up within done_timeout_s and takes in agents that join later. Either "
        "way, in lockstep it waits each step for the agents taking part, goes on without "
        "one silent (or gone) for 3 x done_timeout_s, saying so, and waits for it again "
        "once it reports",
    )
    step_s: float = Field(1.0, gt=0, description="mission seconds per step")
    realtime_speedup: float = Field(
        1.0, gt=0, le=1000, description="realtime: mission s per wall s"
    )
    done_timeout_s: float = Field(
        60.0,
        gt=0,
        description="lockstep: the shaper waits this long for the agents' step; the agents "
        "wait twice as long for the shaper, the source three times for the agents",
    )
    max_steps: int | None = Field(None, ge=1, description="frames stop at this step")
    drain_steps: int = Field(
        0,
        ge=0,
        le=100_000,
        description="steps after the last frame in which the links keep running, so that "
        "the team can finish exchanging: no new image starts, graph messages go first",
    )


class OutputConfig(_Section):
    dir: str | None = Field(
        None,
        description="run folder of `uwmap run` and `uwmap experiment` when no --out is "
        "given; default: runs/<timestamp>-<strategy>",
    )


MissionName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


class Mission(_Section):
    """Everything a run is made of."""

    name: MissionName = "paper"
    scene: SceneConfig = Field(default_factory=SceneConfig)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    link: LinkConfig = Field(default_factory=LinkConfig)
    strategy: StrategyConfig = Field(default_factory=StrategyConfig)
    registration: RegistrationConfig = Field(default_factory=RegistrationConfig)
    clock: ClockConfig = Field(default_factory=ClockConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)
    robots: list[RobotConfig] = Field(min_length=1, max_length=64)

    @model_validator(mode="after")
    def _robots_consistent(self) -> Mission:
        ids = [robot.id for robot in self.robots]
        if len(set(ids)) != len(ids):
            raise ValueError(f"robot ids must be unique, got {ids}")
        if self.link.topology == "hub":
            if self.link.hub_robot is None:
                raise ValueError("link.hub_robot is required when link.topology = 'hub'")
            if self.link.hub_robot not in ids:
                raise ValueError(f"link.hub_robot {self.link.hub_robot} is not one of {ids}")
        for outage in self.link.outages:
            if outage.robots is not None:
                self._outage_is_a_channel(outage.robots, ids)
        return self

    def _outage_is_a_channel(self, robots: tuple[int, int], ids: list[int]) -> None:
        """An outage's two robots name a channel of the topology."""
        link = self.link
        if not set(robots) <= set(ids):
            raise ValueError(f"link.outages robots {robots} are not all in {ids}")
        if robots[0] == robots[1]:
            raise ValueError(f"link.outages robots {robots}: a channel joins two robots")
        if link.topology == "shared":
            raise ValueError(
                f"link.outages robots {robots}: the shared topology is one channel for all, "
                "leave robots unset"
            )
        if link.topology == "hub" and link.hub_robot not in robots:
            raise ValueError(
                f"link.outages robots {robots} is not a channel of the hub topology: every "
                f"channel joins the hub robot {link.hub_robot}"
            )

    @property
    def robot_ids(self) -> list[int]:
        return [robot.id for robot in self.robots]

    def robot(self, robot_id: int) -> RobotConfig:
        for robot in self.robots:
            if robot.id == robot_id:
                return robot
        raise MissionError(f"robot {robot_id} is not in the mission (robots: {self.robot_ids})")
