"""Brake events from the pedal and EMG, and Haufe et al. (2011) labels."""

import numpy as np
import pandas as pd
import pytest

from bci_brake.events import (
    LabelDefinition,
    emg_onsets,
    normal_instants,
    pedal_onsets,
    reaction_times,
    require_events,
    trials,
)
from bci_brake.validation import ConfigError, ValidationError


def _events(rows):
    return pd.DataFrame(rows, columns=["onset", "duration", "trial_type"])


def test_pedal_onsets_hysteresis_and_debounce():
    sf = 100.0
    x = np.zeros(1000)
    x[100:300] = 1.0
    x[302:305] = 0.07  # between release and threshold: still pressed (hysteresis)
    x[305:310] = 1.0
    x[320:330] = 0.5  # re-press 0.1 s after release: chatter, merged
    x[600:700] = 0.5
    np.testing.assert_allclose(pedal_onsets(x, sf), [1.0, 6.0])
    assert pedal_onsets(np.zeros(100), sf).size == 0


def test_pedal_onsets_of_a_noisy_pedal_channel_follow_the_debounce_rule():
    # noise around the thresholds presses every few samples: the per-start loop over the ends took ~10 s for
    # 30 min at 500 Hz (quadratic in the presses; no timing is asserted), and the debounce rule is unchanged
    sf = 500.0
    x = 0.075 + 0.03 * np.random.default_rng(0).standard_normal(int(30 * 60 * sf))
    onsets = pedal_onsets(x, sf, min_gap_s=0.004)
    pressed = np.zeros(x.size, bool)  # the rule written out: hysteresis, then onsets >= min_gap after the last end
    state = False
    for i, v in enumerate(x[:20000]):
        state = True if v > 0.1 else False if v < 0.05 else state
        pressed[i] = state
    starts = np.flatnonzero(np.diff(pressed[:20000].astype(int), prepend=0) == 1)
    ends = np.flatnonzero(np.diff(pressed[:20000].astype(int), prepend=0) == -1)
    kept = [starts[0]] + [s for s in starts[1:] if (s - ends[ends < s][-1]) / sf >= 0.004]
    assert len(kept) > 100
    np.testing.assert_array_equal(onsets[: len(kept) - 1], np.asarray(kept[:-1], float) / sf)


def test_pedal_onsets_rejects_bad_hysteresis():
    with pytest.raises(ConfigError, match="release"):
        pedal_onsets(np.zeros(10), 100.0, threshold=0.1, release=0.2)
    with pytest.raises(ConfigError, match=r"release: expected 0 < release <= threshold \(0.1\), got 0"):
        pedal_onsets(np.zeros(10), 100.0, threshold=0.1, release=0.0)


def _bursty_emg(sf: float = 200.0) -> tuple[np.ndarray, list[float]]:
    """A minute of 2 µV EMG noise with three 0.3 s bursts of 60 µV (at the returned onsets, s)."""
    rng = np.random.default_rng(0)
    emg = rng.normal(size=int(60 * sf)) * 2e-6
    bursts = [10.0, 25.5, 41.0]
    for b in bursts:
        i = int(b * sf)
        emg[i : i + 60] += rng.normal(size=60) * 60e-6
    return emg, bursts


def test_emg_onsets_find_bursts():
    emg, bursts = _bursty_emg()
    found = emg_onsets(emg, 200.0)
    assert found.size == len(bursts)
    np.testing.assert_allclose(found, bursts, atol=0.03)


@pytest.mark.parametrize("offset_v", [1e-3, -20e-3])
def test_emg_onsets_of_a_dc_coupled_channel_start_at_its_bursts(offset_v):
    emg, _ = _bursty_emg()
    # the offset was a step at the first sample for the band-pass: a burst at 0 s
    np.testing.assert_allclose(emg_onsets(emg + offset_v, 200.0), emg_onsets(emg, 200.0), atol=0.011)


def test_emg_onsets_around_gaps_of_missing_samples():
    sf = 200.0
    emg, _ = _bursty_emg(sf)
    clean = emg_onsets(emg, sf)
    emg[:20] = np.nan  # a dropout at the start, one inside normal driving, an Inf at the end
    emg[int(30 * sf) : int(31 * sf)] = np.nan
    emg[-5:] = np.inf
    np.testing.assert_array_equal(emg_onsets(emg, sf), clean)  # one NaN used to leave no onset at all
    assert emg_onsets(np.full(100, np.nan), sf).size == 0


def test_trials_apply_haufe_reaction_time_window():
    ev = _events([
        (10.0, 0, "lead_brake"), (10.6, 0, "brake_onset"),   # target
        (20.0, 0, "lead_brake"), (20.2, 0, "brake_onset"),   # too fast: neither class
        (30.0, 0, "lead_brake"),                              # no response within 1.2 s
        (40.0, 0, "lead_slow"),
        (50.0, 0, "voluntary_brake"), (50.0, 0, "brake_onset"),
        (49.95, 0, "emg_onset"),
    ])  # fmt: skip
    tr = trials(ev)
    assert tr["kind"].tolist() == [
        "target", "lead_brake_unresponsive", "lead_brake_unresponsive", "lead_slow", "voluntary_brake",
    ]
    assert tr["y"].tolist() == [1, -1, -1, 0, 0]
    assert tr.loc[4, "emg_s"] == pytest.approx(49.95)
    np.testing.assert_allclose(reaction_times(ev), [0.6])
    only_slow = trials(ev, LabelDefinition(hard_negatives=("lead_slow",)))
    assert only_slow["y"].tolist() == [1, -1, -1, 0, -1]


def test_the_emg_onset_of_a_press_is_found_however_long_before_the_press():
    ev = _events([
        (9.9, 0, "emg_onset"),                                                  # before the stimulus: not its EMG
        (10.0, 0, "lead_brake"), (10.35, 0, "emg_onset"), (10.8, 0, "brake_onset"),  # EMG 0.45 s before the press
        (20.0, 0, "lead_brake"), (20.7, 0, "brake_onset"),                       # no EMG after the stimulus
        (49.3, 0, "emg_onset"), (50.0, 0, "voluntary_brake"), (50.0, 0, "brake_onset"),  # 0.7 s, self-paced
        (58.0, 0, "emg_onset"), (60.0, 0, "voluntary_brake"), (60.0, 0, "brake_onset"),  # 2 s: another movement
    ])  # fmt: skip
    tr = trials(ev)
    np.testing.assert_allclose(tr["emg_s"], [10.35, np.nan, 49.3, np.nan])
    # without its own EMG a press moves the recording's median EMG-to-pedal delay before it (0.45 and 0.7 s)
    np.testing.assert_allclose(tr["move_s"], [10.35, 20.7 - 0.575, 49.3, 60.0 - 0.575])


def test_normal_instants_keep_three_seconds_from_everything():
    ev = _events([(10.0, 0, "lead_brake"), (10.7, 0, "brake_onset"), (30.0, 0, "voluntary_brake")])
    t = normal_instants(ev, 40.0, LabelDefinition(normal_step_s=0.5), start_s=1.0)
    busy = np.array([10.0, 10.7, 30.0])
    assert t.min() >= 1.0 and t.max() < 40.0
    assert (np.abs(t[:, None] - busy[None]).min(axis=1) >= 3.0).all()
    assert 6.5 in t and 14.0 in t and 6.6 not in t


def test_label_definition_validation_and_round_trip():
    lab = LabelDefinition(target_rt_s=(0.25, 1.0), hard_negatives=("lead_slow",))
    assert LabelDefinition.from_dict(lab.to_dict()) == lab
    with pytest.raises(ConfigError, match="target_rt_s"):
        LabelDefinition(target_rt_s=(1.0, 0.5))
    with pytest.raises(ConfigError, match="hard_negatives"):
        LabelDefinition(hard_negatives=("car_hold",))
    assert LabelDefinition.from_dict({}) == LabelDefinition()  # a missing key keeps the default hard negatives
    assert LabelDefinition.from_dict({"movement_margin_s": 0.1}).hard_negatives == ("lead_slow", "voluntary_brake")


@pytest.mark.parametrize(("field", "value", "message"), [
    ("normal_step_s", float("nan"), "normal_step_s: expected finite seconds >= 0.0001, got nan"),
    ("normal_step_s", 1e-9, "normal_step_s: expected finite seconds >= 0.0001, got 1e-09"),
    ("normal_min_distance_s", float("nan"), "normal_min_distance_s: expected finite seconds >= 0, got nan"),
    ("movement_margin_s", float("inf"), "movement_margin_s: expected finite seconds >= 0, got inf"),
    ("movement_margin_s", "0.1", "movement_margin_s: expected finite seconds >= 0, got '0.1'"),
    ("target_rt_s", (0.3, float("inf")), r"target_rt_s: expected finite seconds \[min, max\]"),
    ("target_rt_s", (0.3,), r"target_rt_s: expected finite seconds \[min, max\]"),
    ("hard_negatives", "lead_slow", "hard_negatives: expected a list of trial kinds, got the string 'lead_slow'"),
    # these were TypeErrors of tuple() and set()
    ("target_rt_s", 5, r"target_rt_s: expected finite seconds \[min, max\], 0 <= min < max, got 5"),
    ("target_rt_s", None, r"target_rt_s: expected finite seconds \[min, max\], 0 <= min < max, got None"),
    ("hard_negatives", None, "hard_negatives: expected a list of trial kinds, got None"),
    ("hard_negatives", [["lead_slow"]], r"hard_negatives: expected a list of trial kinds, got \[\['lead_slow'\]\]"),
])
def test_label_definition_refuses_what_would_drop_windows_silently(field, value, message):
    # NaN passed `< 0` checks: a NaN distance kept no normal driving, a NaN margin no target
    with pytest.raises(ConfigError, match=message):
        LabelDefinition(**{field: value})
    with pytest.raises(ConfigError, match=message):
        LabelDefinition.from_dict({field: value})


def test_label_definition_keeps_hard_negatives_a_tuple():
    """A list stayed a list: the definition and its WindowSpec were unhashable and unequal to their card form, so
    windows cut with the two could not be concatenated."""
    from bci_brake.windows import WindowSpec

    lab = LabelDefinition(hard_negatives=["lead_slow"])
    assert lab.hard_negatives == ("lead_slow",)
    spec = WindowSpec(labels=lab)
    assert WindowSpec.from_dict(spec.to_dict()) == spec
    assert hash(spec) == hash(WindowSpec.from_dict(spec.to_dict()))
    with pytest.raises(ConfigError, match="labels: expected a mapping of label settings, got list"):
        LabelDefinition.from_dict([])


def test_require_events_names_what_is_present():
    with pytest.raises(ValidationError, match="expected lead_brake events, got none.*lead_slow"):
        require_events(_events([(1.0, 0, "lead_slow")]), "lead_brake", "sub-01")


def test_normal_mask_matches_the_grid_at_the_traces_step():
    from bci_brake.events import normal_instants, normal_mask

    events = pd.DataFrame({"onset": [10.0], "duration": [0.0], "trial_type": ["lead_brake"]})
    t = 0.5 + np.arange(400) * 0.05  # a trace scored every 50 ms from its first full window
    mask = normal_mask(events, 20.0, 200.0, t)
    grid = normal_instants(events, 20.0, LabelDefinition(normal_step_s=0.05), start_s=0.5)
    assert mask.sum() == grid.size and np.allclose(t[mask], grid)
    assert not mask[np.abs(t - 10.0) < LabelDefinition().normal_min_distance_s].any()
    assert normal_mask(events, 20.0, 200.0, np.zeros(0)).shape == (0,)
