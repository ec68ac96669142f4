"""Non-overlapping training windows: every target once per epoch, with a context the windowed definition gives."""

import numpy as np
import pytest

from groot_policy.windows import Window, epoch_windows, gather, overlapping_windows, valid_mask

LENGTHS = [23, 7, 40]
H = 10


def contexts(windows, lengths):
    """target (demo, step) -> the steps its window shows it (its own and earlier, within the window)."""
    out = {}
    for w in windows:
        for j, step in enumerate(w.steps()):
            if 0 <= step < lengths[w.demo]:
                out.setdefault((w.demo, int(step)), []).append(tuple(int(s) for s in w.steps()[: j + 1]))
    return out


def test_every_target_appears_once_per_epoch():
    seen = contexts(epoch_windows(LENGTHS, H, np.random.default_rng(0)), LENGTHS)
    assert sorted(seen) == [(d, t) for d, n in enumerate(LENGTHS) for t in range(n)]
    assert all(len(v) == 1 for v in seen.values())


def test_each_context_is_one_the_windowed_definition_gives():
    reference = contexts(overlapping_windows(LENGTHS, H), LENGTHS)
    for seed in range(5):
        for target, (context,) in contexts(epoch_windows(LENGTHS, H, np.random.default_rng(seed)), LENGTHS).items():
            assert context in reference[target]


def test_over_epochs_every_context_length_occurs():
    lengths_seen = set()
    for seed in range(60):
        seen = contexts(epoch_windows([40], H, np.random.default_rng(seed)), [40])
        lengths_seen.add(len(seen[(0, 25)][0]))
    assert lengths_seen == set(range(1, H + 1))


def test_padding_is_masked_and_filled_with_the_nearest_step():
    windows = [w for w in epoch_windows([5], H, np.random.default_rng(3))]
    array = np.arange(5)
    for w in windows:
        mask = valid_mask(w, 5)
        values = gather(array, w)
        assert np.array_equal(values[mask == 1], w.steps()[mask == 1])
        assert set(values[mask == 0]) <= {0, 4}


def test_straightforward_loop_encodes_each_frame_history_times():
    overlapping = overlapping_windows(LENGTHS, H)
    ours = epoch_windows(LENGTHS, H, np.random.default_rng(0))
    frames = lambda ws: sum(H for _ in ws)
    assert frames(overlapping) / frames(ours) > 0.8 * H  # ~10x less encoder work per epoch


def test_latency_windows_pair_a_frame_with_the_next_state_and_the_action_applied_later():
    """The realtime latency augmentation (train.latency_targets): a window step keeps its frame's object tokens,
    takes the next step's arm state and the action demonstrated ``lag`` steps after the frame; past the end of
    a demo, its last step."""
    import torch
    from groot_policy.train import draw_latency, latency_targets, load_train_config
    steps = np.arange(10, dtype=np.float32)[:, None]
    demo = {"centres": steps, "joints": steps * 10, "gripper": steps * 100, "actions": steps * 1000}
    lags = np.array([[2, 3, 2, 4]])
    batch = latency_targets([demo], [Window(0, 5, 4)], ("centres", "joints", "gripper"), lags, "cpu")
    assert batch["centres"][0, :, 0].tolist() == [5, 6, 7, 8]
    assert batch["joints"][0, :, 0].tolist() == [60, 70, 80, 90]
    assert batch["gripper"][0, :, 0].tolist() == [600, 700, 800, 900]
    assert batch["actions"][0, :, 0].tolist() == [7000, 9000, 9000, 9000]
    draws = draw_latency({2: 0.55, 3: 0.4, 4: 0.05}, (400, 10), torch.Generator().manual_seed(0))
    assert set(np.unique(draws)) <= {2, 3, 4} and abs((draws == 2).mean() - 0.55) < 0.03
    assert load_train_config(None, ["latency_steps={2: 0.5, 3: 0.5}"]).latency_steps == {2: 0.5, 3: 0.5}
    for bad in ("{0: 1.0}", "{2: 0.5, 3: 0.2}"):
        with pytest.raises(ValueError, match="latency_steps"):
            load_train_config(None, [f"latency_steps={bad}"])
