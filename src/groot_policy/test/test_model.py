"""The GROOT network: shapes, block-causal history, GMM likelihood, group masking, learning at all."""

import pytest
import torch

from groot_policy.factory import CONFIGS, build_network, config_named
from groot_policy.model import GrootPolicyNet
from groot_policy.trunk import block_causal_mask, gmm_log_prob, gmm_sample

SMALL = config_named("cpu", num_objects=2, group_size=16, gmm_hidden=(64, 64))


def batch(config, b=2, t=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"neighbourhoods": torch.randn(b, t, config.num_objects, config.num_groups, config.group_size, 3,
                                          generator=g) * 0.01,
            "centres": torch.rand(b, t, config.num_objects, config.num_groups, 3, generator=g),
            "joints": torch.randn(b, t, config.joint_dim + config.ee_dim, generator=g),
            "gripper": torch.randn(b, t, config.gripper_dim, generator=g),
            "actions": torch.rand(b, t, config.action_dim, generator=g) * 2 - 1}


@pytest.mark.parametrize("name", sorted(n for n, c in CONFIGS.items() if c.observation == "points"))
def test_shapes_through_the_whole_model(name):
    config = config_named(name, group_size=16)  # fewer neighbours keep the test fast; widths are the config's
    net = GrootPolicyNet(config).eval()
    out = net(batch(config))
    assert out["means"].shape == (2, 4, config.gmm_modes, config.action_dim)
    assert out["stds"].shape == out["means"].shape and out["logits"].shape == (2, 4, config.gmm_modes)
    assert torch.all(out["means"].abs() <= 1) and torch.all(out["stds"] >= config.gmm_min_std)


def test_paper_configuration_is_the_authors():
    c = CONFIGS["paper"]
    assert (c.num_groups, c.group_size, c.encoder_widths, c.embed_dim) == (10, 64, (128, 256, 512), 64)
    assert (c.layers, c.heads, c.head_dim, c.mlp_dim, c.dropout, c.history) == (4, 6, 64, 256, 0.1, 10)
    assert (c.gmm_modes, c.gmm_hidden, c.gmm_min_std, c.mask_ratio, c.temporal_frequency_factor) == \
        (5, (1024, 1024), 1e-4, 0.6, 10.0)
    assert CONFIGS["cpu"].encoder_widths == (32, 64, 128)


def test_block_causal_mask_hides_the_future():
    net = GrootPolicyNet(SMALL).eval()
    data = batch(SMALL, t=5)
    before = net(data)["means"]
    data["joints"][:, 3:] += 5.0          # change steps 3 and 4 only
    data["centres"][:, 3:] += 0.3
    after = net(data)["means"]
    assert torch.allclose(after[:, :3], before[:, :3], atol=1e-6)
    assert not torch.allclose(after[:, 3:], before[:, 3:])
    allowed = block_causal_mask(3, 2)
    assert allowed[0, :2].all() and not allowed[0, 2:].any() and allowed[5].all()


@pytest.mark.parametrize("steps", [1, 3, 10])
def test_newest_action_token_equals_the_full_temporal_pass(steps):
    net = GrootPolicyNet(SMALL).eval()
    data = batch(SMALL, t=steps)
    with torch.no_grad():
        tokens = net.encode_step_tokens(*(data[k] for k in net.observation_keys))
        full = net.temporal_forward(tokens)[:, -1]
        newest = net.newest_action_token(tokens)
    assert newest.shape == full.shape and torch.allclose(newest, full, atol=1e-5)


def test_gmm_log_prob_equals_torch_distributions():
    g = torch.Generator().manual_seed(1)
    params = {"means": torch.rand(3, 4, 5, 7, generator=g) * 2 - 1, "stds": torch.rand(3, 4, 5, 7, generator=g) + 0.05,
              "logits": torch.randn(3, 4, 5, generator=g)}
    actions = torch.rand(3, 4, 7, generator=g) * 2 - 1
    reference = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(logits=params["logits"]),
        torch.distributions.Independent(torch.distributions.Normal(params["means"], params["stds"]), 1))
    assert torch.allclose(gmm_log_prob(params, actions), reference.log_prob(actions), atol=1e-5)


def test_sampling_and_mode():
    params = {"means": torch.tensor([[[0.5] * 7, [-0.5] * 7]]), "stds": torch.full((1, 2, 7), 1e-3),
              "logits": torch.tensor([[5.0, -5.0]])}
    assert torch.allclose(gmm_sample(params, mode=True), torch.full((1, 7), 0.5))
    samples = torch.stack([gmm_sample(params, torch.Generator().manual_seed(s)) for s in range(20)])
    assert (samples - 0.5).abs().max() < 0.02


def test_masking_keeps_exactly_the_configured_number_of_groups():
    net = GrootPolicyNet(SMALL)
    data = batch(SMALL)
    net.train()
    tokens = net.encode_step_tokens(data["neighbourhoods"], data["centres"], data["joints"], data["gripper"])
    assert tokens.shape[2] == 3 + SMALL.num_objects * SMALL.visible_groups == 3 + 2 * 4
    net.eval()  # no masking at inference unless mask_at_inference
    tokens = net.encode_step_tokens(data["neighbourhoods"], data["centres"], data["joints"], data["gripper"])
    assert tokens.shape[2] == 3 + 2 * 10
    masked = GrootPolicyNet(config_named("cpu", group_size=16, mask_at_inference=True)).eval()
    assert masked.groups_kept() == 4


def test_wrong_point_layout_is_refused():
    net = GrootPolicyNet(SMALL)
    data = batch(config_named("cpu", num_objects=3, group_size=16))
    with pytest.raises(ValueError, match=r"point groups \(3, 10, 16\): expected .* \(2, 10, 16\)"):
        net(data)


def test_a_tiny_dataset_is_fit():
    torch.manual_seed(0)
    net = GrootPolicyNet(SMALL)
    data = batch(SMALL, b=4, t=4, seed=3)
    optimiser = torch.optim.AdamW(net.parameters(), lr=1e-3)
    first = net.loss(data).item()
    for _ in range(150):
        optimiser.zero_grad()
        loss = net.loss(data)
        loss.backward()
        optimiser.step()
    assert loss.item() < first - 5.0, (first, loss.item())


def test_checkpoint_round_trip_and_refusal(tmp_path):
    from groot_perception.pointcloud import load_workspace
    from groot_policy.checkpoint import load_checkpoint, save_checkpoint
    net = GrootPolicyNet(SMALL).eval()
    path = tmp_path / "policy.pt"
    save_checkpoint(path, net, load_workspace(), {"dataset_sha256": "abc"})
    loaded, workspace, metadata = load_checkpoint(path, expected=SMALL)
    data = batch(SMALL)
    assert torch.equal(loaded(data)["means"], net(data)["means"])
    assert workspace == load_workspace() and metadata == {"dataset_sha256": "abc"}
    with pytest.raises(ValueError, match=r"configuration differs.*encoder_widths is \(32, 64, 128\), expected "
                                         r"\(128, 256, 512\)"):
        load_checkpoint(path, expected=config_named("paper", group_size=16, gmm_hidden=(64, 64)))
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="unreadable"):
        load_checkpoint(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.pt"]  # no temporary left behind


def test_rgbd_baseline_shapes_and_refused_sizes():
    config = config_named("rgbd-cpu", gmm_hidden=(64, 64))
    net = build_network(config)
    b, t, s = 2, 3, config.image_size
    g = torch.Generator().manual_seed(0)
    batch = {"rgb": torch.randint(0, 255, (b, t, s, s, 3), dtype=torch.uint8, generator=g),
             "depth": torch.rand(b, t, s, s, generator=g) + 0.5,
             "joints": torch.randn(b, t, config.joint_dim + config.ee_dim, generator=g),
             "gripper": torch.randn(b, t, 1, generator=g), "actions": torch.rand(b, t, 7, generator=g) * 2 - 1}
    out = net(batch)
    assert out["means"].shape == (b, t, config.gmm_modes, 7)
    net.loss(batch).backward()
    assert net.image_encoder.trunk[0].weight.grad.abs().sum() > 0      # the images reach the loss
    with pytest.raises(ValueError, match=r"expected \(84, 84, 3\)"):
        net({**batch, "rgb": batch["rgb"][:, :, :64, :64]})


def test_ee_relative_centres_feed_the_offset_from_the_end_effector(tmp_path):
    from groot_perception.pointcloud import load_workspace
    from groot_policy.checkpoint import load_checkpoint, save_checkpoint
    config = config_named("cpu-ee", group_size=16, gmm_hidden=(64, 64))
    net = GrootPolicyNet(config).eval()
    origin = torch.tensor([0.5, 0.0, 0.9])
    net.set_centre_origin(origin)
    data = batch(config)
    seen = []
    hook = net.centre_embedding[0].register_forward_hook(lambda module, inputs, output: seen.append(inputs[0]))
    net(data)
    hook.remove()
    ee_units = (data["joints"][..., 7:10] - origin) / 0.1                     # metres → the centres' 10 cm units
    assert torch.allclose(seen[0][..., :3], data["centres"])
    assert torch.allclose(seen[0][..., 3:], data["centres"] - ee_units[:, :, None, None], atol=1e-5)
    path = tmp_path / "policy.pt"
    save_checkpoint(path, net, load_workspace())
    loaded, _, _ = load_checkpoint(path, expected=config)
    assert torch.equal(loaded.centre_origin, origin)
    assert torch.equal(loaded(data)["means"], net(data)["means"])
    with pytest.raises(ValueError, match="ee_relative_centres needs the end-effector position"):
        GrootPolicyNet(config_named("cpu-ee", ee_dim=0))


def test_a_prefix_cache_plus_the_newest_step_is_the_full_temporal_pass():
    torch.manual_seed(0)
    net = GrootPolicyNet(config_named("cpu", history=5)).eval()
    tokens = torch.randn(2, 5, net.tokens_per_step, net.config.embed_dim)
    with torch.no_grad():
        for steps in range(1, 6):   # from a window of one step (an empty prefix) to a full one
            window = tokens[:, :steps]
            cached = net.newest_action_token_after(window[:, -1:], net.prefix_cache(window[:, :-1]))
            assert torch.allclose(cached, net.temporal_forward(window)[:, -1], atol=1e-5), steps
        prefix = net.prefix_cache(tokens[:, :4])
        assert len(prefix) == net.config.layers and prefix[0][0].shape == (2, net.config.heads,
                                                                            4 * net.tokens_per_step, net.config.head_dim)


def test_a_checkpoint_whose_weights_changed_after_saving_is_refused(tmp_path):
    """Flipped bytes inside a tensor still load with torch.load; the weights digest recorded at saving refuses
    them, and a provenance.json beside a shipped file refuses any change of the file."""
    import json
    from groot_perception.pointcloud import load_workspace
    from groot_policy.checkpoint import file_sha256, load_checkpoint, save_checkpoint
    path = tmp_path / "policy.pt"
    save_checkpoint(path, GrootPolicyNet(SMALL), load_workspace())
    document = torch.load(path, weights_only=True)
    document["state_dict"]["head.means.weight"][0, :4] = float("nan")   # what a few flipped bytes do
    torch.save(document, path)
    with pytest.raises(ValueError, match="do not match the digest recorded when it was saved"):
        load_checkpoint(path)
    save_checkpoint(path, GrootPolicyNet(SMALL), load_workspace())
    (tmp_path / "provenance.json").write_text(json.dumps({"checkpoint": {"file": "policy.pt",
                                                                         "sha256": file_sha256(path)}}))
    load_checkpoint(path)
    with open(path, "r+b") as stream:   # one byte of the zip's padding: the tensors read the same
        stream.seek(-1, 2)
        last = stream.read(1)
        stream.seek(-1, 2)
        stream.write(bytes([last[0] ^ 0xFF]))
    with pytest.raises(ValueError, match="differs from the one recorded in"):
        load_checkpoint(path)
