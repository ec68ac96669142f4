"""The arm's pixels from its joint states: forward kinematics against the stand-in's end-effector pose, the body
against its robot masks, on a recorded sample bag."""


import numpy as np
import pytest

from groot_perception.robot_model import FINGERS_OPEN_M, HAND_YAW, PandaBody, gripper_in_camera, link_frames, robot_mask
from groot_policy.dataset import read_episode

from annotate import SAMPLE_BAGS

BAG = SAMPLE_BAGS[0]
GRIP_SITE_Z = 0.0965   # the stand-in's end-effector pose: the grip site between the fingertips


def camera_frame(T_base_camera, point):
    return np.linalg.inv(T_base_camera) @ np.append(point, 1.0)


@pytest.fixture(scope="module")
def episode():
    frames, _, T_base_camera = read_episode(BAG)
    steps = [frames[s] for s in sorted(frames)
             if all(k in frames[s] for k in ("joints", "fingers", "ee", "depth", "intrinsics", "sim_masks"))]
    return steps, T_base_camera


def test_forward_kinematics_puts_the_hand_where_the_stand_in_reports_it(episode):
    steps, _ = episode
    for frame in steps[::5]:
        hand = link_frames(frame["joints"])[9]
        grip = hand[:3, :3] @ (0.0, 0.0, GRIP_SITE_Z) + hand[:3, 3]
        np.testing.assert_allclose(grip, frame["ee"][:3, 3], atol=2e-3)
        np.testing.assert_allclose(hand[:3, :3], frame["ee"][:3, :3], atol=2e-2)
    assert HAND_YAW == pytest.approx(-np.pi / 4)


def test_the_grip_site_in_the_camera_frame_is_the_stand_ins_end_effector_and_the_fingers_tell_closed(episode):
    """What the tracker follows a carried object with: the reported end-effector position in the camera frame;
    opened for the approach, closed on the cube by the end (the sample bag lifts it)."""
    steps, T = episode
    for frame in steps[::5]:
        gripper = gripper_in_camera(T, frame["joints"], frame["fingers"])
        np.testing.assert_allclose(gripper.position, camera_frame(T, frame["ee"][:3, 3])[:3], atol=2e-3)
        assert gripper.opening_m == pytest.approx(np.abs(frame["fingers"]).sum())
    grippers = [gripper_in_camera(T, f["joints"], f["fingers"]) for f in steps]
    widest = max(grippers, key=lambda g: g.opening_m)
    assert not widest.closed and widest.opening_m > 0.9 * FINGERS_OPEN_M   # opened for the approach
    assert grippers[-1].closed and grippers[-1].opening_m > 0.03           # on the cube, not on nothing


def test_the_body_covers_the_arm_and_leaves_the_cube(episode):
    steps, T = episode
    robot_id = int(steps[0]["sim_masks"].max())
    hit = miss = extra = cube = cube_taken = 0
    for frame in steps[::3]:
        predicted = robot_mask(frame["depth"], frame["intrinsics"], T, frame["joints"], frame["fingers"])
        truth = frame["sim_masks"] == robot_id
        objects = (frame["sim_masks"] > 0) & ~truth
        hit += np.sum(predicted & truth)
        miss += np.sum(~predicted & truth)
        extra += np.sum(predicted & ~truth)
        cube += objects.sum()
        cube_taken += np.sum(predicted & objects)
    assert hit / (hit + miss) > 0.8          # measured 0.88
    assert hit / (hit + extra) > 0.97        # measured 1.00
    assert cube_taken / cube < 0.01          # measured 0.0007


def test_bad_joint_states_are_named():
    with pytest.raises(ValueError, match="7 finite arm joint"):
        link_frames([0.0] * 6)
    with pytest.raises(ValueError, match="2 finite finger"):
        PandaBody().segments([0.0] * 7, [0.04, np.nan])
    with pytest.raises(ValueError, match="2 finite finger"):
        gripper_in_camera(np.eye(4), [0.0] * 7, [0.04])
