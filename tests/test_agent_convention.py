"""The registration -> graph edge adapter against the truth: frames rendered by the
source's camera at known poses, registered by the real registration."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from uwmap.common.frames import wrap_angle
from uwmap.mission import paths
from uwmap.mosaic_source import camera
from uwmap.mosaic_source import scene as scene_mod
from uwmap.robot_agent import pose as P
from uwmap.robot_agent import registration
from uwmap.robot_agent.frontend import edge_from_registration


@pytest.fixture(scope="module")
def scene() -> np.ndarray:
    return scene_mod.generate_scene(width_px=768, height_px=768, seed=3)


@pytest.mark.parametrize(
    "ref_pose, mov_pose",
    [
        ((380.0, 380.0, 0.0), (410.5, 372.0, 0.0)),
        ((380.0, 380.0, 0.6), (395.0, 401.0, 0.75)),
        ((380.0, 380.0, -2.0), (360.0, 395.0, -2.3)),
    ],
)
def test_edge_from_registration_matches_the_truth(scene, ref_pose, mov_pose):
    cam = camera.Camera(frame_px=128)
    frames = [
        cam.render(scene, paths.Pose(x, y, P.heading_from_camera_angle(t), 1.0), robot=1, step=0)
        for x, y, t in (ref_pose, mov_pose)
    ]
    reg = registration.register(*(registration.prepare_frame(f) for f in frames))
    assert reg.trusted, reg.reason
    (dx, dy, dtheta), cov, log_scale = edge_from_registration(reg, reference_scale=1.0)
    truth = gtsam.Pose2(*ref_pose).between(gtsam.Pose2(*mov_pose))
    assert (dx, dy) == pytest.approx((truth.x(), truth.y()), abs=0.5)
    assert wrap_angle(dtheta - truth.theta()) == pytest.approx(0.0, abs=0.01)
    assert abs(log_scale) < 0.05
    assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_a_frame_at_its_measured_altitude_gives_world_pixels_and_updates_at_the_plan(scene):
    """Frames taken 6% above and 3% below the planned altitude: the edge uses the DVL's
    altitude of the reference frame, and its Update, read at the planned altitude as a
    peer reads it, gives the same edge."""
    from uwmap.robot_agent import updates as U
    from uwmap.robot_agent.frontend import Frontend

    cam = camera.Camera(frame_px=128)
    poses = [(380.0, 380.0, 0.3, 1.06), (405.0, 392.0, 0.35, 0.97)]
    front = Frontend(1, scales={1: 1.0})
    for vertex, (x, y, t, s) in enumerate(poses):
        pose = paths.Pose(x, y, P.heading_from_camera_angle(t), s)
        proposal, _ = front.own_frame(vertex, cam.render(scene, pose, robot=1, step=vertex), s)
    assert proposal.edge is not None, proposal.reason
    truth = gtsam.Pose2(*poses[0][:3]).between(gtsam.Pose2(*poses[1][:3]))
    dx, dy, dtheta = proposal.edge.measurement
    assert (dx, dy) == pytest.approx((truth.x(), truth.y()), abs=0.4)
    assert proposal.measurement is not None
    peer_edge = U.edge_of(U.update_of(proposal.edge, proposal.measurement), reference_scale=1.0)
    assert peer_edge.measurement == pytest.approx(proposal.edge.measurement, abs=1e-4)
    assert np.allclose(peer_edge.covariance, proposal.edge.covariance, rtol=1e-4)


def _registration_options(pairs, **frontend_options) -> list[dict]:
    """What a Frontend asks the registration for each (reference, moving, kind) of
    ``pairs``, every frame blank and every registration untrusted."""
    from uwmap.robot_agent.frontend import Frontend

    asked: list[dict] = []

    def register(reference, moving, **options):
        asked.append(options)
        return registration.Registration(0.0, 0.0, 0.0, 1.0, np.eye(4), 0.0, False, "fake")

    front = Frontend(1, prepare=lambda image: image, register=register, **frontend_options)
    for ref in {ref for pair in pairs for ref in pair[:2]}:
        front.add_frame(ref, np.zeros((8, 8), np.uint8))
    for reference, moving, kind in pairs:
        front.register_pair(reference, moving, kind, 0.1)
    return asked


def test_own_loops_skip_the_every_rotation_search_and_inter_robot_pairs_keep_it():
    from uwmap.common.vertex import VertexRef

    asked = _registration_options(
        [
            (VertexRef(1, 0), VertexRef(1, 40), "loop"),
            (VertexRef(1, 40), VertexRef(2, 7), "inter_robot"),
        ]
    )
    assert asked[0].get("every_rotation") is False
    assert asked[1].get("every_rotation", True) is True


def _asked_of_an_inter_robot_pair(**frontend_options) -> dict:
    from uwmap.common.vertex import VertexRef

    pair = (VertexRef(1, 3), VertexRef(2, 7), "inter_robot")
    return _registration_options([pair], **frontend_options)[0]


def test_inter_robot_pairs_go_without_the_every_rotation_search_when_told():
    assert _asked_of_an_inter_robot_pair(peer_rotation_search=False)["every_rotation"] is False
    assert "every_rotation" not in _asked_of_an_inter_robot_pair(peer_rotation_search=True)


def test_an_inter_robot_edge_takes_the_peer_covariance_scale_on_top_of_the_cameras():
    """A registration against another robot's image is as confident as the spectral peak
    says, times the camera's scale, times the peer images' own: loops take the camera's
    only."""
    from uwmap.common.vertex import VertexRef
    from uwmap.robot_agent.frontend import Frontend

    covariance = np.diag([0.04, 0.09, 1e-5, 1e-4])

    def register(reference, moving, **options):
        return registration.Registration(3.0, 1.0, 0.01, 1.0, covariance, 0.95, True, "fake")

    def edge_covariance(**scales) -> dict[str, np.ndarray]:
        front = Frontend(1, prepare=lambda image: image, register=register, **scales)
        refs = (VertexRef(1, 0), VertexRef(1, 40), VertexRef(2, 7))
        for ref in refs:
            front.add_frame(ref, np.zeros((8, 8), np.uint8))
        kinds = {"loop": (refs[0], refs[1]), "inter_robot": (refs[1], refs[2])}
        found = {kind: front.register_pair(a, b, kind, 0.01) for kind, (a, b) in kinds.items()}
        return {kind: proposal.edge.covariance for kind, proposal in found.items()}

    plain = edge_covariance()
    scaled = edge_covariance(covariance_scale=2.0, peer_covariance_scale=3.0)
    assert np.allclose(scaled["loop"], 2.0 * plain["loop"])
    assert np.allclose(scaled["inter_robot"], 6.0 * plain["inter_robot"])
