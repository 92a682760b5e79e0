"""The realistic camera and vehicle (docs/world.md): every effect off by default (the paper
mission's frames are today's, bit for bit), and each one, when on, changes the frames the
way it should."""

from __future__ import annotations

import hashlib
import math

import cv2
import numpy as np
import pytest

from uwmap.common.errors import MissionError, WireError
from uwmap.common.wire import CameraFrame
from uwmap.mission.loading import load_mission, mission_to_toml
from uwmap.mission.model import Mission
from uwmap.mission.paths import Pose, mission_paths
from uwmap.mosaic_source.camera import Camera, camera_from_config
from uwmap.mosaic_source.vehicle import fly
from uwmap.mosaic_source.world import World

N = 128

# The paper mission over a fixed synthetic floor, rendered by the World at these steps,
# hashed (frames and truth) with the code as it was before any of the realistic options
# existed. A new OpenCV or NumPy that samples or draws differently changes it too: then
# check that paper frames still equal the plain Camera's (the next test) and renew it
# (renewed with opencv-python-headless 5.1.0.95 and numpy 2.4.6, as PyPI gave them).
PAPER_STEPS = [0, 1, 2, 40, 41, 80, 150, 151, 300, 437, 512]
PAPER_HASH = "ec5e520fe5ff8ecb649925f72d160856598b0230cd943eb1eb1d3f6c60631891"


def synthetic_floor(width: int, height: int) -> np.ndarray:
    rng = np.random.default_rng(20240614)
    noise = rng.integers(0, 256, (height // 4, width // 4), dtype=np.uint8)
    return cv2.resize(noise, (width, height), interpolation=cv2.INTER_LINEAR)


@pytest.fixture(scope="module")
def paper() -> tuple[Mission, np.ndarray]:
    mission = load_mission("paper")
    return mission, synthetic_floor(mission.scene.width_px, mission.scene.height_px)


def test_paper_frames_are_bit_identical_to_before(paper):
    mission, scene = paper
    world = World.from_mission(mission, scene)
    digest = hashlib.sha256()
    for step in PAPER_STEPS:
        for frame, t in world.render(step, float(step)):
            digest.update(frame.image.tobytes())
            values = [t.robot, t.step, t.vertex, t.x_px, t.y_px, t.heading_rad, t.scale]
            digest.update(np.array(values).tobytes())
    assert digest.hexdigest() == PAPER_HASH


def test_paper_flies_its_plan_and_knows_its_altitude_exactly(paper):
    mission, scene = paper
    world = World.from_mission(mission, scene)
    planned = mission_paths(mission, (scene.shape[1], scene.shape[0]))
    plain = camera_from_config(mission.camera)
    for step in (0, 200):
        for frame, truth in world.render(step, float(step)):
            path = planned[frame.robot]
            pose = path.pose(truth.vertex)
            assert (truth.x_px, truth.y_px, truth.heading_rad) == (
                pose.x_px,
                pose.y_px,
                pose.heading_rad,
            )
            assert truth.scale == pose.scale == frame.altitude_scale == path.scale
            assert math.isnan(frame.compass_rad)
            again = plain.render(scene, pose, robot=frame.robot, step=step)
            assert np.array_equal(frame.image, again)


# -- the camera's effects on a flat floor ------------------------------------------------


def realistic_camera(
    *overrides: str, name: str = "realistic", sensor: bool = True, auto_exposure: bool = True
) -> Camera:
    """The mission's camera, its sensor (noise) and auto-exposure optional."""
    mission = load_mission(name, overrides=list(overrides))
    config = mission.camera.model_copy(
        update={
            "sensor": mission.camera.sensor if sensor else None,
            "auto_exposure": mission.camera.auto_exposure if auto_exposure else None,
        }
    )
    return camera_from_config(config, mission.vehicle, step_s=mission.clock.step_s)


FLAT = np.full((700, 700), 128, np.uint8)
LEVEL = Pose(350.0, 350.0, 0.4, 1.0)


def corners_and_centre(frame: np.ndarray) -> tuple[float, float]:
    corners = [frame[:8, :8], frame[:8, -8:], frame[-8:, :8], frame[-8:, -8:]]
    return max(float(c.mean()) for c in corners), float(frame[60:68, 60:68].mean())


def test_the_lamp_leaves_the_corners_at_most_half_as_bright_as_the_centre():
    # the realistic lamp, water and lens at a fixed exposure, without the veil (which adds
    # light near the lamp's side), snow or noise
    camera = realistic_camera(
        "camera.snow.per_frame=0", "camera.water.backscatter=0", sensor=False, auto_exposure=False
    )
    frame = camera.render(FLAT, LEVEL, robot=1, step=0)
    corner, centre = corners_and_centre(frame)
    assert 0 < corner <= 0.5 * centre < 255
    assert abs(centre - 128) < 2  # 1.0 at the centre at nominal altitude: the floor's grey


def test_higher_is_darker_at_a_fixed_exposure():
    camera = realistic_camera("camera.snow.per_frame=0", auto_exposure=False)
    means = [
        camera.render(FLAT, Pose(350.0, 350.0, 0.4, scale), robot=1, step=0).mean()
        for scale in (0.9, 1.0, 1.1)
    ]
    assert means[0] > means[1] > means[2]
    assert means[2] < 0.95 * means[1]


def test_auto_exposure_brings_the_mean_back_after_a_climb():
    camera = realistic_camera("camera.snow.per_frame=0")
    target = camera.auto_exposure.target_dn
    means = []
    for step in range(16):
        scale = 1.0 if step < 5 else 1.12  # the vehicle climbs 0.4 m at step 5
        frame = camera.render(FLAT, Pose(350.0, 350.0, 0.4, scale), robot=1, step=step)
        means.append(float(frame.mean()))
    assert abs(means[4] - target) < 3
    assert means[5] < target - 10  # the climb darkens the first frame up there
    assert all(abs(m - target) < 3 for m in means[11:])  # six frames later it is back
    # deterministic: the same sequence again, and a step rendered again keeps its gain
    again = realistic_camera("camera.snow.per_frame=0")
    frames = [
        again.render(FLAT, Pose(350.0, 350.0, 0.4, 1.0 if s < 5 else 1.12), robot=1, step=s)
        for s in range(8)
    ]
    assert np.array_equal(frames[6], again.render(FLAT, Pose(350, 350, 0.4, 1.12), robot=1, step=6))
    assert abs(frames[7].mean() - means[7]) < 1e-9


def test_marine_snow_is_new_in_every_frame_and_bright():
    # no noise: the snow alone differs
    camera = realistic_camera("camera.snow.per_frame=20", sensor=False, auto_exposure=False)
    first = camera.render(FLAT, LEVEL, robot=1, step=1)
    second = camera.render(FLAT, LEVEL, robot=1, step=2)
    assert np.array_equal(first, camera.render(FLAT, LEVEL, robot=1, step=1))
    diff = first.astype(int) - second.astype(int)
    assert (diff != 0).mean() > 0.005  # a few discs of a few pixels each
    assert first.max() == 255  # some flakes saturate
    bare = realistic_camera("camera.snow.per_frame=0", sensor=False, auto_exposure=False)
    without = bare.render(FLAT, LEVEL, robot=1, step=1)
    assert (first.astype(int) >= without.astype(int)).all()  # light is only added


def test_backscatter_lights_a_black_floor_and_murky_water_more():
    black = np.zeros((700, 700), np.uint8)
    veils = []
    for name in ("realistic", "murky"):
        camera = realistic_camera(
            "camera.snow.per_frame=0", name=name, sensor=False, auto_exposure=False
        )
        veils.append(camera.render(black, LEVEL, robot=1, step=0).mean())
    assert 5 < veils[0] < veils[1]


def test_water_too_murky_to_see_the_floor_in_is_refused_not_rendered_as_nan():
    """At the model's darkest water the lamps' light is e^-134 of itself by the time it
    is back: the veil over it overflowed float32 and every frame came out black."""
    water = ["camera.water.c_per_m=20", "camera.water.b_per_m=20"]
    with pytest.raises(MissionError, match="camera.water: .* the floor cannot be seen"):
        realistic_camera(*water)
    realistic_camera(name="murky")  # the murkiest shipped water is seen


def test_motion_blur_smears_along_the_track_only():
    scene = np.zeros((700, 700), np.float32)
    scene[350, 350] = 255
    scene = cv2.GaussianBlur(scene, (0, 0), 1.0) * 30  # a small bright dot
    scene = np.clip(scene, 0, 255).astype(np.uint8)
    v, u = np.mgrid[0:N, 0:N]

    def spread(frame: np.ndarray) -> tuple[float, float]:
        w = frame.astype(float) / frame.sum()
        cu, cv = (w * u).sum(), (w * v).sum()
        return (w * (u - cu) ** 2).sum(), (w * (v - cv) ** 2).sum()

    heading = math.pi / 2  # travelling along +y: the frame's +u
    pose = Pose(350.0, 350.0, heading, 1.0)
    still = spread(Camera(frame_px=N).render(scene, pose, robot=1, step=0))
    moving = Camera(frame_px=N, exposure_steps=0.1)  # 10 % of a step's travel: 3 px
    blurred = spread(moving.render(scene, pose, robot=1, step=0, velocity_px=(0.0, 30.0)))
    assert blurred[0] - still[0] == pytest.approx(3.0**2 / 12, abs=0.1)  # a 3 px line
    assert abs(blurred[1] - still[1]) < 0.02


def test_forward_scatter_blurs_more_in_murkier_water():
    optics = [
        camera_from_config(load_mission(name).camera, load_mission(name).vehicle).optics
        for name in ("realistic", "murky")
    ]
    sigmas = [o.light(1.0, 0.0, 0.0)[2] for o in optics]
    assert 0.5 < sigmas[0] < sigmas[1]
    assert optics[0].light(1.2, 0.0, 0.0)[2] > sigmas[0]  # and with range


# -- the vehicle ---------------------------------------------------------------------------


def test_a_tilted_frame_centre_still_sees_the_truth_pose():
    scene = np.zeros((800, 800), np.uint8)
    cv2.circle(scene, (400, 400), 3, 255, -1)  # the marked point
    cv2.circle(scene, (440, 400), 3, 255, -1)  # and one beside it
    camera = Camera(frame_px=N)
    v, u = np.mgrid[0:N, 0:N]
    level = camera.render(scene, Pose(400.0, 400.0, 0.0, 1.0), robot=1, step=0)
    for roll, pitch, heading, scale in [(2, -2, 0.3, 1.0), (4, 3, -2.0, 1.2), (-3, 0, 1.0, 0.8)]:
        frame = camera.render(
            scene,
            Pose(400.0, 400.0, heading, scale),
            robot=1,
            step=0,
            roll_rad=math.radians(roll),
            pitch_rad=math.radians(pitch),
        ).astype(float)
        near = (u - 63.5) ** 2 + (v - 63.5) ** 2 < 10**2  # the centre point's blob
        w = frame * near
        assert abs((w * u).sum() / w.sum() - 63.5) < 0.05
        assert abs((w * v).sum() / w.sum() - 63.5) < 0.05
    # a tilt moves what is off the centre: the other point is not where the level frame has it
    tilted = camera.render(
        scene, Pose(400.0, 400.0, 0.0, 1.0), robot=1, step=0, pitch_rad=math.radians(3)
    )
    assert not np.array_equal(tilted, level)


def small_mission(**vehicle: object) -> Mission:
    mission = load_mission("paper")
    data = mission.model_dump()
    data["vehicle"].update(vehicle)
    return Mission.model_validate(data)


def test_the_flight_starts_on_its_plan_repeats_and_never_runs_past_the_end():
    mission = small_mission(
        altitude_std_m=0.1,
        roll_std_deg=1.0,
        pitch_std_deg=1.0,
        heading_std_deg=2.0,
        speed_std=0.2,
        dvl_altitude_std=0.005,
    )
    planned = mission_paths(mission, (4416, 3312))
    for path in planned.values():
        flown = fly(path, mission.vehicle)
        again = fly(path, mission.vehicle)
        assert np.array_equal(flown.xy_px, again.xy_px)
        assert np.array_equal(flown.scales, again.scales)
        assert flown.pose(0) == path.pose(0)  # the known start pose is the truth
        assert flown.frames == path.frames
        along = np.cumsum(np.hypot(*np.diff(flown.xy_px, axis=0).T))
        planned_length = np.sum(np.hypot(*np.diff(path.xy_px, axis=0).T))
        assert along[-1] <= planned_length + 1e-6
        assert np.abs(flown.xy_px - path.xy_px).max() > 1  # the speed varied
        assert 0.05 < np.std(flown.scales - path.scale) * 3.35 < 0.2
        assert np.std(np.degrees(flown.roll_rad)) < 2
    one, two = (fly(planned[r], mission.vehicle) for r in (1, 2))
    assert not np.allclose(one.roll_rad[:100], two.roll_rad[:100])  # seeded per robot


def test_the_dvl_reads_the_altitude_within_its_noise_and_the_compass_the_heading():
    mission = small_mission(altitude_std_m=0.1, dvl_altitude_std=0.005, compass_std_deg=1.0)
    scene = np.full((3312, 4416), 100, np.uint8)
    world = World.from_mission(mission, scene)
    errors, headings = [], []
    for step in range(0, 300, 3):
        for frame, truth in world.render(step, float(step)):
            assert frame.altitude_scale != truth.scale
            errors.append(frame.altitude_scale / truth.scale - 1)
            headings.append(math.remainder(frame.compass_rad - truth.heading_rad, math.tau))
    assert np.abs(errors).max() < 5 * 0.005 and 0.003 < np.std(errors) < 0.007
    assert 0.5 < np.degrees(np.std(headings)) < 1.5


def test_the_flown_footprints_are_checked_against_the_scene():
    mission = small_mission(altitude_std_m=3.0, altitude_tau_steps=2)
    with pytest.raises(MissionError, match="flown path .* footprint reaches x .* roll .* deg"):
        World.from_mission(mission, np.zeros((3312, 4416), np.uint8))


# -- the wire ------------------------------------------------------------------------------


def test_camera_frames_carry_the_dvl_and_the_compass_strictly():
    image = np.arange(12, dtype=np.uint8).reshape(3, 4)
    plain = CameraFrame(1, 2, 2.0, image)
    assert plain.altitude_scale == 1.0 and math.isnan(plain.compass_rad)
    back = CameraFrame.decode(plain.encode())
    assert back.altitude_scale == 1.0 and math.isnan(back.compass_rad)
    assert np.array_equal(back.image, image)
    full = CameraFrame.decode(CameraFrame(1, 2, 2.0, image, 1.0375, -0.25).encode())
    assert (full.altitude_scale, full.compass_rad) == (1.0375, -0.25)
    assert len(plain.encode()) == 34 + 12
    for altitude, compass, reason in [
        (0.0, 0.0, "bad_altitude"),
        (-1.0, 0.0, "bad_altitude"),
        (math.nan, 0.0, "non_finite"),
        (math.inf, 0.0, "non_finite"),
        (1.0, math.inf, "non_finite"),
        (1.0, -math.inf, "non_finite"),
    ]:
        with pytest.raises(WireError) as caught:
            CameraFrame.decode(CameraFrame(1, 2, 2.0, image, altitude, compass).encode())
        assert caught.value.reason == reason


# -- the missions --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["realistic", "murky"])
def test_the_realistic_missions_load_round_trip_and_keep_the_paper_paths(name, tmp_path):
    mission = load_mission(name)
    path = tmp_path / f"{name}.toml"
    path.write_text(mission_to_toml(mission))
    assert load_mission(path) == mission
    paper = load_mission("paper")
    assert mission.robots == paper.robots and mission.link.rate_bps == paper.link.rate_bps
    assert mission.link.metres_per_px == 0.0302
    assert mission.camera.lamps and mission.camera.water and mission.camera.snow
    assert mission.camera.sensor and mission.camera.auto_exposure


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("camera.water={}", "camera.water: camera.water needs jerlov, or both c_per_m"),
        ("camera.water={jerlov='7C'}", "camera.water.jerlov: Input should be 'IB'"),
        ("camera.water={c_per_m=0.2, b_per_m=0.5}", "cannot exceed attenuation"),
        ("camera.snow={per_frame=3}", "camera.snow needs at least one camera.lamps"),
        ("camera.lamps=[{position_m=[0, 30, 0]}]", "within 20 m"),
        ("camera.lamps=[{beam='spot'}]", "camera.lamps.0.beam: Input should be 'cos_power'"),
        ("vehicle.roll_std_deg=-1", "vehicle.roll_std_deg: Input should be greater than"),
        ("vehicle.opening_deg=180", "vehicle.opening_deg: Input should be less than 170"),
        ("vehicle.wobble=1", "vehicle.wobble: unknown key; allowed: altitude_m"),
        ("camera.auto_exposure={rate=2}", "camera.auto_exposure.rate: Input should be less"),
    ],
)
def test_bad_realism_options_name_the_key(override, expected):
    with pytest.raises(MissionError) as caught:
        load_mission(overrides=[override])
    assert expected in str(caught.value)


def test_the_lamp_field_follows_the_formula_for_a_lamp_at_the_camera():
    # a lamp at the camera, BP = cos^2: on a level floor at altitude h the light at angle t
    # off the axis is cos^2 t (beam) cos t (incidence) cos^2 t (1/R^2) exp(-2c h (1/cos t - 1))
    mission = load_mission(
        overrides=[
            "camera.lamps=[{beam_exponent=2}]",
            "camera.water={c_per_m=0.5, b_per_m=0.0}",
        ]
    )
    optics = camera_from_config(mission.camera, mission.vehicle).optics
    field = optics.light(1.0, 0.0, 0.0)[0]
    v, u = np.mgrid[0:N, 0:N] - (N - 1) / 2
    cos = optics.focal_px / np.sqrt(u * u + v * v + optics.focal_px**2)
    h = mission.vehicle.altitude_m
    expected = cos**5 * np.exp(-2 * 0.5 * h * (1 / cos - 1))
    assert np.abs(field / expected - 1).max() < 0.005
    higher = optics.light(1.2, 0.0, 0.0)[0]  # 20 % higher: 1/1.44 and 0.67 m more water
    assert higher[63, 63] == pytest.approx(np.exp(-0.5 * 2 * 0.2 * h) / 1.44, rel=0.01)
