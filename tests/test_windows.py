"""Windows: where they are cut, their labels, and their raw content."""

import numpy as np
import pytest

from bci_brake.events import EMG_TO_PEDAL_S, LabelDefinition
from bci_brake.validation import ChannelError, ConfigError, ValidationError
from bci_brake.windows import WindowSet, WindowSpec, extract_windows, sliding_windows
from tests.helpers import make_recording


@pytest.fixture(scope="module")
def rec():
    return make_recording(duration_s=120.0)


def test_default_spec_is_one_second_of_raw_eeg():
    spec = WindowSpec()
    assert spec.n_times(200.0) == 200
    assert spec.length_s == pytest.approx(1.0)
    assert WindowSpec.from_dict(spec.to_dict()) == spec


def test_stimulus_windows_labels_and_instants(rec):
    spec = WindowSpec()
    ws = extract_windows([rec], spec)
    stims = rec.events_of("lead_brake")
    targets = ws.t[ws.y == 1]
    # without EMG the leg moves at the press (0.7 s) minus EMG_TO_PEDAL_S (0.1 s): the offsets up to
    # 0.6 - 0.05 s make targets
    kept = [o for o in spec.offsets_s if o <= 0.7 - EMG_TO_PEDAL_S - spec.labels.movement_margin_s + 1e-9]
    assert kept == [0.45, 0.50, 0.55]
    late = extract_windows([make_recording(duration_s=120.0, rt_s=0.62)], spec)  # movement at 0.52 s
    assert (late.y == 1).sum() == stims.size  # only the 0.45 s target is before it
    assert targets.size == len(kept) * stims.size
    rel = (targets[:, None] - stims[None]).ravel()
    for off in spec.offsets_s:
        assert np.isclose(rel, off, atol=1 / 200).sum() == (stims.size if off in kept else 0)
    assert ws.X.shape == (len(ws), 60, 200) and ws.X.dtype == np.float32
    # the window's last sample is the scored instant
    data = rec.eeg_data()
    i = int(np.flatnonzero(ws.y == 1)[0])
    end = int(round(ws.t[i] * 200))
    np.testing.assert_allclose(ws.X[i], data[:, end - 199 : end + 1].astype(np.float32))


def test_non_targets_are_normal_driving_or_hard_negatives(rec):
    ws = extract_windows([rec], WindowSpec())
    busy = rec.events["onset"].to_numpy()
    neg = ws.t[ws.y == 0]
    slow = rec.events_of("lead_slow")[0]
    vol = rec.events_of("voluntary_brake")[0]
    far = np.abs(neg[:, None] - busy[None]).min(axis=1) >= 3.0
    # hard negatives: lead_slow at the stimulus offsets; voluntary at press - median RT + offsets
    near_slow = np.abs(neg - slow - 0.5) <= 0.08
    near_vol = np.abs(neg - (vol - 0.7) - 0.5) <= 0.08
    assert (far | near_slow | near_vol).all()
    assert near_slow.sum() == 3 and near_vol.sum() == 3


def test_no_hard_negatives_when_disabled(rec):
    ws = extract_windows([rec], WindowSpec(labels=LabelDefinition(hard_negatives=())))
    busy = rec.events["onset"].to_numpy()
    neg = ws.t[ws.y == 0]
    assert (np.abs(neg[:, None] - busy[None]).min(axis=1) >= 3.0).all()


def test_pedal_anchor(rec):
    ws = extract_windows([rec], WindowSpec(anchor="pedal", offsets_s=(-0.2, -0.1)))
    presses = rec.events_of("brake_onset")
    rel = ws.t[ws.y == 1][:, None] - presses[None]
    assert (np.isclose(rel, -0.2, atol=0.006) | np.isclose(rel, -0.1, atol=0.006)).any(axis=1).all()


def test_sliding_windows_are_a_strided_view(rec):
    X, t, y = sliding_windows(rec, WindowSpec(), step_s=0.05)
    assert not X.flags.owndata
    np.testing.assert_allclose(np.diff(t), 0.05)
    assert t[0] == pytest.approx(199 / 200)
    stims = rec.events_of("lead_brake")
    # intention ground truth: between the stimulus and the press (0.7 s)
    inside = (t[:, None] >= stims[None]) & (t[:, None] <= stims[None] + 0.7)
    np.testing.assert_array_equal(y, inside.any(axis=1).astype(int))


def test_channel_order_and_missing_channels(rec):
    order = list(reversed(rec.eeg_names))
    ws = extract_windows([rec], WindowSpec(), ch_names=order)
    base = extract_windows([rec], WindowSpec())
    np.testing.assert_array_equal(ws.X, base.X[:, ::-1])
    short = make_recording(n_channels=59)
    with pytest.raises(ChannelError, match="expected 60 channels, got 59: missing O2"):
        extract_windows([short], WindowSpec(), ch_names=rec.eeg_names)


def test_errors_for_short_recordings_and_missing_events(rec):
    with pytest.raises(ValidationError, match="at least 1 s"):
        extract_windows([make_recording(duration_s=0.5, stim_every_s=100)], WindowSpec())
    no_events = make_recording(duration_s=30.0, stim_every_s=100.0)
    no_events.events = no_events.events[no_events.events["trial_type"] == "lead_slow"]
    with pytest.raises(ValidationError, match="expected emergency brakings"):
        extract_windows([no_events], WindowSpec())
    with pytest.raises(ConfigError, match="anchor"):
        WindowSpec(anchor="frame")
    with pytest.raises(ConfigError, match=r"offsets_s: expected each offset once, got \[0.45, 0.45, 0.5\]"):
        WindowSpec(offsets_s=[0.45, 0.45, 0.5])  # the trial's window twice: an emergency would count double


def test_concatenate_and_subset():
    a = extract_windows([make_recording(subject="01")], WindowSpec())
    b = extract_windows([make_recording(subject="02", seed=1)], WindowSpec())
    both = WindowSet.concatenate([a, b])
    assert len(both) == len(a) + len(b) and both.subjects == ["01", "02"]
    only_b = both.subset(both.subject == "02")
    np.testing.assert_array_equal(only_b.X, b.X)
    assert sum(both.class_counts().values()) == len(both)


def test_bad_channels_are_interpolated_whatever_the_spelling_asked_for():
    from bci_brake.channels import EEG_60, standard_montage

    rec = make_recording(duration_s=60.0)
    rec.raw.set_montage(standard_montage(), verbose="error")
    rec.raw._data[EEG_60.index("T7")] = 0.0  # a flat electrode, marked bad
    rec.raw.info["bads"] = ["T7"]
    rows = [extract_windows(rec, ch_names=[t7, cz, "Pz", "C3", "C4", "CP5", "FC5"]).X[:, 0]
            for t7, cz in (("T7", "Cz"), ("T3", "Cz"), ("t7", "CZ"))]
    assert rows[0].std() > 0  # interpolated
    np.testing.assert_array_equal(rows[1], rows[0])
    np.testing.assert_array_equal(rows[2], rows[0])
    # from all good channels, whichever others are asked for: not zeros alone, not a copy of one neighbour
    full = rec.eeg_data()[EEG_60.index("T7")]
    np.testing.assert_allclose(rec.eeg_data(["T7"])[0], full, rtol=1e-10, atol=1e-20)
    np.testing.assert_allclose(rec.eeg_data(["Cz", "T7"])[1], full, rtol=1e-10, atol=1e-20)


def test_target_windows_end_before_the_movement_in_samples_off_the_grid():
    import dataclasses

    rec = make_recording(duration_s=60.0)
    ev = rec.events  # shift every event 2.7 ms off the 200 Hz grid
    rec.events = ev.assign(onset=ev["onset"] + 0.0027)
    for labels in (LabelDefinition(), LabelDefinition(movement_margin_s=0.0), LabelDefinition(target_end="pedal")):
        spec = dataclasses.replace(WindowSpec(), labels=labels)
        ws = extract_windows(rec, spec)
        tr = __import__("bci_brake.events", fromlist=["trials"]).trials(rec.events, labels)
        targets = tr[tr["y"] == 1]
        limit = targets["pedal_s"] if labels.target_end == "pedal" else targets["move_s"] - labels.movement_margin_s
        end_sample = np.round(ws.t[ws.y == 1] * rec.sfreq)
        nearest = np.searchsorted(targets["stim_s"].to_numpy(), ws.t[ws.y == 1]) - 1
        assert (end_sample / rec.sfreq <= limit.to_numpy()[nearest] + 1e-9).all()


def test_sliding_windows_of_a_recording_shorter_than_a_window_is_one_line():
    spec = WindowSpec(window_s=0.5, context_s=0.4)  # 230.4 samples at 256 Hz: windows of 230
    assert len(sliding_windows(make_recording(duration_s=230 / 256, sfreq=256.0), spec)[0]) == 1
    rec = make_recording(duration_s=0.5)
    with pytest.raises(ValidationError, match=r"sub-01: expected a recording of at least 1 s \(context_s \+ window_s\), got 0.5 s"):
        sliding_windows(rec, WindowSpec())


def test_extract_windows_takes_a_recording_of_exactly_one_window_in_samples():
    spec = WindowSpec(window_s=0.5, context_s=0.4)  # 230.4 samples at 256 Hz: windows of 230
    rec = make_recording(duration_s=230 / 256, sfreq=256.0)
    ws = extract_windows(rec, spec.sliding())
    assert ws.X.shape[0] == 1 and ws.X.shape[2] == 230
    np.testing.assert_array_equal(ws.X[0], sliding_windows(rec, spec)[0][0].astype(np.float32))
    with pytest.raises(ValidationError, match="expected a recording of at least 0.9 s"):
        extract_windows(make_recording(duration_s=229 / 256, sfreq=256.0), spec.sliding())


def test_self_paced_brakes_alone_are_targets_of_any_intention():
    import dataclasses

    rec = make_recording(duration_s=60.0)
    ev = rec.events  # drop the emergencies: their stimuli and the presses that answered them
    answered = ev["onset"].isin(ev.loc[ev["trial_type"] == "lead_brake", "onset"] + 0.7)
    rec.events = ev[(ev["trial_type"] != "lead_brake") & ~answered].reset_index(drop=True)
    with pytest.raises(ValidationError, match="01.*: expected emergency brakings .*, got none"):
        extract_windows(rec, WindowSpec())
    spec = dataclasses.replace(WindowSpec(), labels=LabelDefinition(intention="any"))
    ws = extract_windows(rec, spec)  # the median reaction time of the literature places them
    assert (ws.y == 1).sum() > 0
