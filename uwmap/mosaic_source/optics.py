"""Light on the way from the lamps to the floor and back into the camera (Jaffe 1990,
McGlamery 1980): the lamps' pattern on the floor, attenuation over lamp -> floor -> camera,
the backscatter veil of the lit water and marine snow. Pure, float32 where it is per pixel;
docs/world.md gives the formulas and their sources.

Units: metres in the camera's frame (x = +u forward, y = +v starboard, z = the optical axis,
down when level); light relative to a white floor at the frame centre at nominal altitude,
level, in the mission's water (1.0 there), so the water and the lamps' power set how the
light changes with the geometry, and ``sensor.white_e`` how many electrons that 1.0 is.
"""

from __future__ import annotations

import math

import numpy as np

from uwmap.common import frames
from uwmap.common.errors import MissionError
from uwmap.mission.model import CameraConfig, LampConfig, SnowConfig, VehicleConfig

GRID = 33  # the light is smooth: computed on GRID x GRID rays (edges included), interpolated
VEIL_SAMPLES = 192  # along each ray, log-spaced from the port to VEIL_REACH altitudes
PORT_M = 0.05  # the veil starts at the camera's port; a lamp is no closer than this
VEIL_REACH = 8.0  # nominal altitudes
# the lamps' light on the floor below, at least (a floor any darker is not seen, and the
# veil, relative to it, overflows float32)
MIN_REFERENCE = 1e-12


def beam_pattern(lamp: LampConfig, cos_off_axis: np.ndarray) -> np.ndarray:
    """BP of the angle off the lamp's axis: cos^k or a Gaussian, 0 behind the lamp."""
    cos = np.clip(cos_off_axis, 0.0, 1.0)
    if lamp.beam == "cos_power":
        return cos**lamp.beam_exponent
    angle = np.arccos(cos)
    sigma = math.radians(lamp.beam_sigma_deg)
    return np.where(cos > 0, np.exp(-0.5 * (angle / sigma) ** 2), 0.0)


def henyey_greenstein(g: float, cos_angle: np.ndarray) -> np.ndarray:
    """The phase function per steradian (integrates to 1 over the sphere)."""
    return (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * cos_angle) ** 1.5)


class Optics:
    """What the lamps, the lens and the water do to one camera's frames; what does not change
    from frame to frame (rays, the veil along each ray, cos^4) is computed once."""

    def __init__(self, camera: CameraConfig, vehicle: VehicleConfig) -> None:
        n = camera.frame_px
        self.frame_px = n
        self.lamps = list(camera.lamps)
        self.altitude_m = vehicle.altitude_m
        self.focal_px = frames.focal_px(n, vehicle.opening_deg)
        water = camera.water
        self.c, self.b = water.coefficients if water is not None else (0.0, 0.0)
        self.forward_scatter_px = water.forward_scatter_px if water is not None else 0.0
        self.snow: SnowConfig | None = camera.snow
        centre = (n - 1) / 2
        # the coarse rays run from edge to edge; linear interpolation between them is the
        # matrix product up @ coarse @ up.T
        coarse = np.linspace(0.0, n - 1.0, GRID)
        position = np.arange(n) * (GRID - 1) / (n - 1)
        low = np.minimum(position.astype(int), GRID - 2)
        up = np.zeros((n, GRID))
        up[np.arange(n), low] = 1 - (position - low)
        up[np.arange(n), low + 1] = position - low
        self._up = up.astype(np.float32)
        cu, cv = np.meshgrid(coarse - centre, coarse - centre)
        rays = np.stack([cu.ravel(), cv.ravel(), np.full(cu.size, self.focal_px)], axis=1)
        self.rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)  # (GRID^2, 3)
        v, u = np.mgrid[0:n, 0:n] - centre
        cos = self.focal_px / np.sqrt(u * u + v * v + self.focal_px**2)
        self.cos4 = (cos**4).astype(np.float32) if camera.lens_cos4 else None
        self.reference = 1.0
        if self.lamps:
            below = self._direct(self.altitude_m, np.eye(3), np.array([[0.0, 0.0, 1.0]]))
            self.reference = float(below[0])
            if not self.reference > MIN_REFERENCE:
                if self.c * self.altitude_m > 10.0:  # the water, not the lamps' aim
                    raise MissionError(
                        f"camera.water: light from the lamps to the floor and back "
                        f"({2 * self.altitude_m:.3g} m at c = {self.c:g} per m) is "
                        f"{self.reference:.1e} of what it was: the floor cannot be seen"
                    )
                raise MissionError("camera.lamps: they do not light the floor below the camera")
        self.veil_table: np.ndarray | None = None
        if water is not None and water.backscatter > 0 and self.b > 0:
            self._tabulate_veil(water.backscatter, water.phase_g)

    # -- the lamps on the floor ------------------------------------------------------------

    def _direct(self, altitude_m: float, rotation: np.ndarray, rays: np.ndarray) -> np.ndarray:
        """Light from the floor along each ray (camera frame) relative to the reference:
        sum of power BP cos(incidence) exp(-c (Rs + Rc)) / Rs^2 over the lamps."""
        world = rays @ rotation.T  # the rays in a level frame, z down
        camera = np.array([0.0, 0.0, -altitude_m])  # the floor is z = 0
        along = altitude_m / world[:, 2]  # Rc
        floor = camera + along[:, None] * world
        axis = rotation[:, 2]
        total = np.zeros(len(rays))
        for lamp in self.lamps:
            beam = floor - (camera + rotation @ np.asarray(lamp.position_m))
            reach = np.maximum(np.linalg.norm(beam, axis=1), 1e-3)  # Rs
            off_axis = beam @ axis / reach
            incidence = np.clip(beam[:, 2] / reach, 0.0, 1.0)
            attenuation = np.exp(-self.c * (reach + along))
            total += lamp.power * beam_pattern(lamp, off_axis) * incidence * attenuation / reach**2
        return total / self.reference

    def _irradiance(self, points: np.ndarray) -> np.ndarray:
        """Irradiance at points in the water (camera frame, any leading shape), relative to
        the reference's lamp term, without the water between them and the camera."""
        total = np.zeros(points.shape[:-1])
        for lamp in self.lamps:
            beam = points - np.asarray(lamp.position_m)
            reach = np.maximum(np.linalg.norm(beam, axis=-1), PORT_M)
            off_axis = beam[..., 2] / reach  # the lamp looks along the camera's axis
            total += lamp.power * beam_pattern(lamp, off_axis) * np.exp(-self.c * reach) / reach**2
        return total

    # -- the veil -------------------------------------------------------------------------

    def _tabulate_veil(self, strength: float, g: float) -> None:
        """The single-scattering integral along each coarse ray from the port to range t,
        b p(angle) E(point) exp(-c t) dt, for t on a log grid: a frame only looks it up at
        the range where its ray meets the floor. In evenly lit water this is
        B_inf (1 - exp(-c z)), the veil of the revised model (Akkaynak & Treibitz 2018)."""
        self.veil_t = np.geomspace(PORT_M, VEIL_REACH * self.altitude_m, VEIL_SAMPLES)
        points = self.veil_t[None, :, None] * self.rays[:, None, :]  # (rays, t, 3)
        integrand = np.zeros(points.shape[:2])
        for lamp in self.lamps:
            beam = points - np.asarray(lamp.position_m)
            reach = np.maximum(np.linalg.norm(beam, axis=-1), PORT_M)
            # scattering angle: from the lamp's direction to the way back to the camera
            back = -np.einsum("rtk,rk->rt", beam, self.rays) / reach
            irradiance = beam_pattern(lamp, beam[..., 2] / reach) * np.exp(-self.c * reach)
            integrand += lamp.power * irradiance / reach**2 * henyey_greenstein(g, back)
        integrand *= self.b * np.exp(-self.c * self.veil_t)[None, :]
        steps = np.diff(self.veil_t)[None, :] * 0.5 * (integrand[:, 1:] + integrand[:, :-1])
        cumulative = np.concatenate([np.zeros((len(self.rays), 1)), np.cumsum(steps, axis=1)], 1)
        # radiance ratio to the white floor's, whose radiance is I raw / pi
        self.veil_table = math.pi * strength * cumulative / self.reference

    def _veil(self, along: np.ndarray) -> np.ndarray:
        assert self.veil_table is not None
        index = np.log(along / PORT_M) / math.log(self.veil_t[-1] / PORT_M) * (VEIL_SAMPLES - 1)
        index = np.clip(index, 0, VEIL_SAMPLES - 1 - 1e-6)
        low = index.astype(np.int64)
        frac = index - low
        rows = np.arange(len(along))
        table = self.veil_table
        return table[rows, low] * (1 - frac) + table[rows, low + 1] * frac

    # -- per frame --------------------------------------------------------------------------

    def light(
        self, scale: float, roll_rad: float, pitch_rad: float
    ) -> tuple[np.ndarray | None, np.ndarray | None, float]:
        """For a frame at ``scale`` x the nominal altitude and this tilt: the lamps' light on
        the floor per pixel (None without lamps), the veil per pixel (None without) and the
        forward-scatter blur sigma in pixels."""
        altitude = scale * self.altitude_m
        rotation = frames.camera_rotation(0.0, roll_rad, pitch_rad)  # heading: no matter
        along = altitude / (self.rays @ rotation.T)[:, 2]
        field = veil = None
        if self.lamps:
            field = self._upsample(self._direct(altitude, rotation, self.rays))
        if self.veil_table is not None:
            veil = self._upsample(self._veil(along))
        sigma = self.forward_scatter_px * self.b * altitude / rotation[2, 2]
        return field, veil, sigma

    def _upsample(self, coarse: np.ndarray) -> np.ndarray:
        """The frame's pixels, linearly interpolated from the GRID x GRID rays."""
        grid = coarse.reshape(GRID, GRID).astype(np.float32)
        return self._up @ grid @ self._up.T

    def add_snow(self, light: np.ndarray, rng: np.random.Generator) -> int:
        """Add this frame's flakes to ``light`` in place: a Poisson number of particles, each
        at a random pixel and distance, lit by the lamps, seen as a blurred disc. Returns how
        many."""
        snow = self.snow
        if snow is None:
            return 0
        n = self.frame_px
        count = int(rng.poisson(snow.per_frame))
        if count == 0:
            return 0
        uv = rng.uniform(-0.5, n - 0.5, (count, 2))
        distance = rng.uniform(*snow.distance_m, count)
        radius = rng.uniform(*snow.radius_px, count)
        centre = (n - 1) / 2
        rays = np.column_stack([uv - centre, np.full(count, self.focal_px)])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        lit = self._irradiance(distance[:, None] * rays) * np.exp(-self.c * distance)
        brightness = snow.albedo * lit / self.reference
        # every flake in a window of the same size about its pixel, all at once
        reach = int(math.ceil(snow.radius_px[1] + 1))
        offsets = np.arange(-reach, reach + 2)
        cols = np.floor(uv[:, 0]).astype(int)[:, None] + offsets  # (count, window)
        rows = np.floor(uv[:, 1]).astype(int)[:, None] + offsets
        du, dv = cols - uv[:, :1], rows - uv[:, 1:]
        dist = np.sqrt(du[:, None, :] ** 2 + dv[:, :, None] ** 2)  # (count, rows, cols)
        disc = np.clip((radius + 0.5)[:, None, None] - dist, 0, 1)  # a one-pixel soft edge
        value = (brightness[:, None, None] * disc).astype(np.float32)
        inside = (rows[:, :, None] >= 0) & (rows[:, :, None] < n)
        inside = inside & (cols[:, None, :] >= 0) & (cols[:, None, :] < n) & (disc > 0)
        r_index = np.broadcast_to(rows[:, :, None], disc.shape)[inside]
        c_index = np.broadcast_to(cols[:, None, :], disc.shape)[inside]
        np.add.at(light, (r_index, c_index), value[inside])
        return count
