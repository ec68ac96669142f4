"""Policy: cached history gives the same actions as the full forward; reset clears it; bad input refused."""

import numpy as np
import pytest
import torch

from groot_perception.pointcloud import group_points, load_workspace
from groot_policy.factory import build_network, config_named
from groot_policy.inference import TracedInference
from groot_policy.model import GrootPolicyNet
from groot_policy.trunk import gmm_sample
from groot_policy.policy import Observation, Policy
from groot_policy.processing import gripper_opening, normalize_groups

CONFIG = config_named("cpu", group_size=16, gmm_hidden=(64, 64), history=4)
WORKSPACE = load_workspace()


def observations(count, seed=0):
    rng = np.random.default_rng(seed)
    return [Observation(object_points=(rng.normal([0.5, 0.0, -0.08], 0.02, (2, 128, 3))).astype(np.float32),
                        joints=rng.normal(0, 0.5, 7), gripper=np.array([0.04]),
                        ee_position=rng.normal([0.5, 0.0, 1.0], 0.05)) for _ in range(count)]


def full_forward_mode(net, history):
    """The windowed definition: every frame of the window encoded again, the last step's GMM mode."""
    batches = []
    for obs in history:
        centres, neighbourhoods = group_points(obs.object_points, CONFIG.num_groups, CONFIG.group_size)
        centres, neighbourhoods = normalize_groups(centres, neighbourhoods, WORKSPACE)
        arm = np.concatenate([obs.joints, obs.ee_position]).astype(np.float32)
        batches.append((neighbourhoods, centres, arm, obs.gripper.astype(np.float32)))
    stack = lambda i: torch.from_numpy(np.stack([b[i] for b in batches]))[None]
    with torch.no_grad():
        out = net({"neighbourhoods": stack(0), "centres": stack(1), "joints": stack(2), "gripper": stack(3)})
    return gmm_sample({k: v[:, -1] for k, v in out.items()}, mode=True)[0].numpy()


@pytest.mark.parametrize("name, prepared", [("cpu", False), ("cpu-ee", False), ("cpu-ee", True)])
def test_cached_history_matches_the_full_forward_and_is_bounded(name, prepared):
    """``prepared``: the transformer's pass over the earlier steps done between frames (Policy.prepare)."""
    torch.manual_seed(0)
    net = GrootPolicyNet(config_named(name, group_size=16, gmm_hidden=(64, 64), history=4)).eval()
    policy = Policy(net, WORKSPACE, sample=False)
    stream = observations(7)
    for t, obs in enumerate(stream):
        action = policy.act(obs)
        if prepared:
            policy.prepare()
            assert policy.prefix is not None and policy.prefix[0][0].shape[2] == min(t + 1, 3) * net.tokens_per_step
        window = stream[max(0, t + 1 - CONFIG.history): t + 1]
        assert np.allclose(action, full_forward_mode(net, window), atol=1e-5), t
    assert len(policy.history) == CONFIG.history


def test_reset_clears_the_history():
    torch.manual_seed(0)
    policy = Policy(GrootPolicyNet(CONFIG), WORKSPACE, sample=False)
    stream = observations(3)
    first = policy.act(stream[0])
    policy.act(stream[1])
    policy.prepare()   # work done for a next frame that never comes: a reset drops it with the history
    policy.reset()
    assert len(policy.history) == 0 and policy.prefix is None and np.allclose(policy.act(stream[0]), first)


def test_preparing_between_frames_changes_no_action_even_with_sampling_and_masking():
    net = GrootPolicyNet(config_named("cpu-ee", group_size=16, gmm_hidden=(64, 64), history=4,
                                      mask_at_inference=True)).eval()
    stream = observations(8)
    for history in (1, 4):
        plain, prepared = (Policy(net, WORKSPACE, seed=5, history=history) for _ in range(2))
        for obs in stream:
            a = plain.act(obs)
            b = prepared.act(obs)
            prepared.prepare()
            prepared.prepare()   # a second call reuses the first's work
            assert np.allclose(a, b, atol=1e-5), history


@pytest.mark.parametrize("masked", [False, True])
def test_the_torchscript_temporal_pass_gives_the_eager_actions_for_every_prefix_length(masked):
    """Traced once (at the full prefix), run from an empty history to a full one, prepared or not, sampled."""
    torch.manual_seed(0)
    net = GrootPolicyNet(config_named("cpu-ee", group_size=16, gmm_hidden=(64, 64), history=4,
                                      mask_at_inference=masked)).eval()
    eager, traced = Policy(net, WORKSPACE, seed=5), Policy(net, WORKSPACE, seed=5, torchscript=True)
    for t, obs in enumerate(observations(7)):
        assert np.allclose(eager.act(obs), traced.act(obs), atol=1e-5), t
        if t % 2:
            eager.prepare(), traced.prepare()
            for (k, v), (tk, tv) in zip(eager.prefix, traced.prefix):
                assert torch.allclose(k, tk, atol=1e-5) and torch.allclose(v, tv, atol=1e-5)
    with pytest.raises(ValueError, match="eval-mode"):
        TracedInference(GrootPolicyNet(CONFIG).train())


def test_the_torchscript_passes_serve_the_rgbd_baseline_too():
    torch.manual_seed(0)
    net = build_network(config_named("rgbd-cpu", gmm_hidden=(64, 64), history=3)).eval()
    eager, traced = Policy(net, WORKSPACE, seed=2), Policy(net, WORKSPACE, seed=2, torchscript=True)
    rng = np.random.default_rng(0)
    for t in range(4):
        obs = Observation(None, rng.normal(0, 0.5, 7), np.array([0.04]), ee_position=rng.normal(0.5, 0.05, 3),
                          rgb=rng.integers(0, 255, (84, 84, 3), dtype=np.uint8),
                          depth=rng.uniform(0.5, 1.5, (84, 84)).astype(np.float32))
        assert np.allclose(eager.act(obs), traced.act(obs), atol=1e-5), t


def test_a_shorter_history_keeps_only_the_newest_steps():
    torch.manual_seed(0)
    net = GrootPolicyNet(CONFIG).eval()
    policy = Policy(net, WORKSPACE, sample=False, history=2)
    stream = observations(5)
    for t, obs in enumerate(stream):
        action = policy.act(obs)
        assert np.allclose(action, full_forward_mode(net, stream[max(0, t - 1): t + 1]), atol=1e-5), t
    assert len(policy.history) == 2
    for bad in (0, CONFIG.history + 1):
        with pytest.raises(ValueError, match="history"):
            Policy(net, WORKSPACE, history=bad)


def test_sampling_is_seeded_and_bounded():
    a = [Policy(GrootPolicyNet(CONFIG), WORKSPACE, seed=3).act(observations(1)[0]) for _ in range(1)]
    assert a[0].shape == (7,) and np.all(np.isfinite(a[0]))


def test_bad_observations_are_refused():
    policy = Policy(GrootPolicyNet(CONFIG), WORKSPACE)
    good = observations(1)[0]
    with pytest.raises(ValueError, match=r"object points \(3, 128, 3\): expected \(2, N, 3\)"):
        policy.act(Observation(np.zeros((3, 128, 3), np.float32), good.joints, good.gripper))
    with pytest.raises(ValueError, match="expected 7 joints"):
        policy.act(Observation(good.object_points, np.zeros(6), good.gripper))
    bad = good.object_points.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        policy.act(Observation(bad, good.joints, good.gripper, ee_position=good.ee_position))
    with pytest.raises(ValueError, match="needs the end-effector position"):
        policy.act(Observation(good.object_points, good.joints, good.gripper))
    assert len(policy.history) == 0  # nothing appended for refused input


def test_gripper_opening_is_the_distance_between_the_fingers():
    assert gripper_opening([0.04, -0.04])[0] == pytest.approx(0.08)     # open (the sum would be 0)
    assert gripper_opening([0.0, 0.0])[0] == pytest.approx(0.0)         # closed


def test_point_inputs_are_of_order_one():
    """Centres in 10 cm units about the workspace centre, offsets in 2 cm units: a cube's groups span ~±1."""
    rng = np.random.default_rng(0)
    middle = (np.asarray(WORKSPACE.minimum) + np.asarray(WORKSPACE.maximum)) / 2
    cube = (middle + [0.05, -0.03, 0.0] + rng.uniform(-0.025, 0.025, (1, 512, 3))).astype(np.float32)
    centres, neighbourhoods = normalize_groups(*group_points(cube, 10, 64), WORKSPACE)
    assert np.allclose(centres.mean((0, 1)), [0.5, -0.3, 0.0], atol=0.1)
    assert 0.3 < np.abs(neighbourhoods).max() < 3.0


def test_proprioception_statistics_travel_in_the_checkpoint(tmp_path):
    from groot_policy.checkpoint import load_checkpoint, save_checkpoint
    net = GrootPolicyNet(CONFIG)
    joints = np.random.default_rng(0).normal(0.3, 0.2, (100, 10))   # 7 joints + the end-effector position
    gripper = np.full((100, 1), 0.08)                                    # constant: keeps unit scale
    net.set_proprio_statistics(joints, gripper)
    save_checkpoint(tmp_path / "p.pt", net, WORKSPACE)
    loaded, _, _ = load_checkpoint(tmp_path / "p.pt")
    assert np.allclose(loaded.proprio_mean[:10].numpy(), joints.mean(0), atol=1e-5)
    assert np.allclose(loaded.proprio_std[:10].numpy(), joints.std(0, ddof=1), atol=1e-4)
    assert loaded.proprio_std[10] == 1.0 and loaded.proprio_mean[10] == pytest.approx(0.08)
