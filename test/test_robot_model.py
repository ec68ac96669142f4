"""The arm's pixels from its joint states: forward kinematics against the stand-in's end-effector pose, the body
against its robot masks, on a recorded sample bag."""


import numpy as np
import pytest

from groot_perception.robot_model import HAND_YAW, PandaBody, link_frames, robot_mask
from groot_policy.dataset import read_episode

from annotate import SAMPLE_BAGS

BAG = SAMPLE_BAGS[0]
GRIP_SITE_Z = 0.0965   # the stand-in's end-effector pose: the grip site between the fingertips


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
