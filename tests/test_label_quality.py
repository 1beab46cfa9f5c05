"""label_quality: i_eeg and p_eeg of a labels table against the recording's own events."""

import numpy as np
import pandas as pd
import pytest

from bci_brake.events import trials
from bci_brake.label_quality import label_quality
from tests.helpers import make_recording


def _labels(rec, i_eeg, p_eeg):
    t = np.arange(0, rec.duration_s, 0.05)
    return pd.DataFrame({"subject": rec.subject, "session": "", "run": "", "frame": np.arange(t.size), "t_sim": t,
                         "t_eeg": t, "p_eeg": p_eeg(t), "i_eeg": i_eeg(t).astype(np.int8), "i_brake": 0,
                         "quality": "ok", "model": "m@1"})


def test_flags_false_onsets_and_calibration_against_the_events():
    rec = make_recording(duration_s=120.0)
    tr = trials(rec.events)
    em = tr[tr["kind"] == "target"]
    stim = em["stim_s"].to_numpy()
    # flag the first three emergencies 0.5 s after the stimulus (before the 0.7 s press), plus one false onset
    # in normal driving at 55 s (5 s from the emergencies at 50 and 60 s)
    def i_eeg(t):
        on = np.zeros(t.size, bool)
        for s in stim[:3]:
            on |= (t >= s + 0.5) & (t < s + 0.6)
        on |= (t >= 55.0) & (t < 55.2)
        return on

    def p_eeg(t):
        inside = np.zeros(t.size, bool)
        for s, e in zip(stim, em["pedal_s"]):
            inside |= (t >= s) & (t <= e)
        return np.where(inside, 0.9, 0.01)

    q = label_quality(_labels(rec, i_eeg, p_eeg), rec)
    assert q["n_frames"] == len(_labels(rec, i_eeg, p_eeg))  # skip_s is 0 by default: every frame counts
    assert q["n_emergencies"] == stim.size and q["emergencies_flagged_before_pedal"] == 3
    assert q["false_onsets"] == 1
    assert q["false_onsets_per_min"] == pytest.approx(1 / q["normal_minutes"])
    assert q["precision"] == pytest.approx(6 / 10) and 0 < q["recall"] < 0.5
    assert q["mean_p_normal"] == pytest.approx(0.01) and 0.0 < q["intention_rate"] < 0.1
    assert q["ece"] < 0.1  # p is 0.9 inside intention and 0.01 outside: close to the truth
    # the calibration seconds are left out
    later = label_quality(_labels(rec, i_eeg, p_eeg), rec, skip_s=35.0)
    assert later["n_emergencies"] == int((stim >= 35.0).sum()) and later["emergencies_flagged_before_pedal"] == 0


def test_emergencies_the_frames_do_not_cover_are_not_counted():
    rec = make_recording(duration_s=120.0)
    labels = _labels(rec, lambda t: np.zeros(t.size, bool), lambda t: np.full(t.size, 0.01))
    none = label_quality(labels, rec, skip_s=500.0)  # every frame within the skipped seconds
    assert none["n_frames"] == 0 and none["n_emergencies"] == 0 and none["emergencies_flagged_before_pedal"] == 0
    em = trials(rec.events)
    em = em[em["kind"] == "target"]
    cut = float(em["stim_s"].iloc[1]) + 0.3  # the labels stop between the second emergency's stimulus and pedal
    part = label_quality(labels[labels["t_eeg"] < cut], rec)
    assert part["n_emergencies"] == 1


def test_emergencies_inside_a_gap_or_a_run_of_frames_not_ok_are_not_counted():
    rec = make_recording(duration_s=120.0)
    labels = _labels(rec, lambda t: np.zeros(t.size, bool), lambda t: np.full(t.size, 0.01))
    em = trials(rec.events)
    em = em[em["kind"] == "target"]
    s = float(em["stim_s"].iloc[1])
    around = ((labels["t_eeg"] >= s - 0.5) & (labels["t_eeg"] <= s + 1.0)).to_numpy()  # the stimulus to past the pedal
    assert label_quality(labels, rec)["n_emergencies"] == len(em)
    # 1.5 s of frames dropped around the second emergency counted it, scored as missed
    assert label_quality(labels[~around], rec)["n_emergencies"] == len(em) - 1
    masked = labels.assign(quality=np.where(around, "artifact", "ok"))
    assert label_quality(masked, rec)["n_emergencies"] == len(em) - 1
    # a gap over part of its span leaves frames to flag it at: counted
    assert label_quality(labels[~(around & (labels["t_eeg"] < s + 0.2).to_numpy())], rec)["n_emergencies"] == len(em)


def test_a_file_of_several_recordings_is_read_for_the_one_asked_and_bad_arguments_are_named(tmp_path):
    from bci_brake.labeling import write_labels
    from bci_brake.validation import ValidationError

    rec, other = make_recording(duration_s=60.0), make_recording(duration_s=60.0, seed=1, subject="02")
    flat = (lambda t: np.zeros(t.size, bool), lambda t: np.full(t.size, 0.01))
    both = pd.concat([_labels(rec, *flat), _labels(other, *flat)], ignore_index=True)
    write_labels(both, tmp_path / "labels.parquet")
    alone = pd.Series(label_quality(_labels(rec, *flat), rec))  # equals() takes NaN for NaN
    assert pd.Series(label_quality(both, rec)).equals(alone)
    assert pd.Series(label_quality(tmp_path / "labels.parquet", rec)).equals(alone)
    # rows of another driver measured against this one's events looked plausible
    with pytest.raises(ValidationError, match="labels: expected rows of sub-02, got only rows of subject '01' "
                                              "session '' run ''"):
        label_quality(_labels(rec, *flat), other)
    for kwargs, message in [({"skip_s": float("nan")}, "skip_s: expected a finite number of seconds >= 0, got nan"),
                            ({"skip_s": "30"}, "skip_s: expected a finite number of seconds >= 0, got '30'"),
                            ({"definition": "haufe"}, "definition: expected a LabelDefinition, got str")]:
        with pytest.raises(ValidationError, match=message):
            label_quality(both, rec, **kwargs)
    with pytest.raises(ValidationError, match="labels: expected columns t_eeg, p_eeg, i_eeg, quality, got missing "
                                              "p_eeg"):
        label_quality(both.drop(columns="p_eeg"), rec)
    with pytest.raises(ValidationError, match="recording: expected a Recording"):
        label_quality(both, "sub-01.vhdr")
    assert label_quality(both.iloc[:0], rec)["n_frames"] == 0  # no frame: nothing to measure, no error


def test_labels_that_are_no_decisions_are_refused_not_counted():
    """A NaN i_eeg was true to astype(bool): a table without decisions flagged every emergency; a text t_eeg was
    the comparison's TypeError."""
    from bci_brake.validation import ValidationError

    rec = make_recording(duration_s=60.0)
    labels = _labels(rec, lambda t: np.zeros(t.size, bool), lambda t: np.full(t.size, 0.01))
    with pytest.raises(ValidationError, match=r"i_eeg: expected 0/1 on frames of quality ok, got nan at row 0 "
                                              r"\(1200 rows like it\)"):
        label_quality(labels.assign(i_eeg=np.nan), rec)
    with pytest.raises(ValidationError, match="i_eeg: expected 0/1 on frames of quality ok, got 0.7"):
        label_quality(labels.assign(i_eeg=0.7), rec)
    with pytest.raises(ValidationError, match="t_eeg: expected numbers"):
        label_quality(labels.assign(t_eeg="x"), rec)
    masked = labels.assign(i_eeg=np.where(labels.index < 10, np.nan, 0.0), quality=np.where(labels.index < 10,
                                                                                           "artifact", "ok"))
    assert label_quality(masked, rec)["n_frames"] == len(labels) - 10  # NaN where the frame is not counted


def test_tables_from_other_tools_are_checked_before_they_are_counted():
    from bci_brake.validation import ValidationError

    rec = make_recording(duration_s=60.0)
    labels = _labels(rec, lambda t: (t > 30.0) & (t < 30.2), lambda t: np.full(t.size, 0.01))
    q = label_quality(labels, rec)
    # a NaN decision counted as an alarm, a text "0" too, and a percentage passed for a probability
    half = labels.assign(i_eeg=np.where(labels.index % 2, np.nan, labels["i_eeg"]))
    with pytest.raises(ValidationError, match=r"i_eeg: expected 0/1 on frames of quality ok, got nan at row 1 "):
        label_quality(half, rec)
    with pytest.raises(ValidationError, match=r"p_eeg: expected probabilities in \[0, 1\], got 50 at row 0"):
        label_quality(labels.assign(p_eeg=50.0), rec)  # 50 %
    with pytest.raises(ValidationError, match="labels: expected each column once, got quality more than once"):
        label_quality(pd.concat([labels, labels[["quality"]]], axis=1), rec)
    # the same numbers written as text count as numbers; a NaN decision where the frame is not counted is fine
    as_text = labels.assign(i_eeg=labels["i_eeg"].astype(str), t_eeg=labels["t_eeg"].astype(str))
    assert pd.Series(label_quality(as_text, rec)).equals(pd.Series(q))
    masked = labels.assign(quality=np.where(labels.index == 3, "outside_recording", "ok"),
                           i_eeg=np.where(labels.index == 3, np.nan, labels["i_eeg"]))
    assert label_quality(masked, rec)["n_frames"] == q["n_frames"] - 1


def test_labels_of_one_recording_stacked_twice_are_refused():
    from bci_brake.validation import ValidationError

    rec = make_recording(duration_s=60.0)
    labels = _labels(rec, lambda t: (t > 30.0) & (t < 30.2), lambda t: np.full(t.size, 0.01))
    stacked = pd.concat([labels, labels.assign(model="m@2")], ignore_index=True)  # two runs of `label`
    # every frame was counted twice and the frame step read 0 s, so false onsets per minute came out NaN
    with pytest.raises(ValidationError, match=r"labels: expected one row per frame of sub-01, got frame 0 more "
                                              rf"than once \({len(labels)} rows like it\)"):
        label_quality(stacked, rec)
    with pytest.raises(ValidationError, match=r"labels: expected one row per frame of sub-01"):
        label_quality(stacked.drop(columns=["subject", "session", "run"]), rec)
    other = make_recording(duration_s=60.0, seed=1, subject="02")
    both = pd.concat([labels, _labels(other, lambda t: t < 0, lambda t: np.full(t.size, 0.01))], ignore_index=True)
    assert label_quality(both, rec)["n_frames"] == len(labels)  # frame numbers restart in each recording


def test_a_table_with_nullable_or_arrow_columns_counts_as_the_numpy_one():
    rec = make_recording(duration_s=60.0)
    labels = _labels(rec, lambda t: (t > 30.0) & (t < 30.2), lambda t: np.full(t.size, 0.01))
    from bci_brake.validation import ValidationError

    q = label_quality(labels.assign(quality=np.where(labels.index == 3, "artifact", labels["quality"])), rec)
    assert q["n_frames"] == len(labels) - 1
    for dtypes in ("numpy_nullable", "pyarrow"):  # e.g. pd.read_parquet(path, dtype_backend=...)
        typed = labels.convert_dtypes(dtype_backend=dtypes)
        typed.loc[3, "quality"] = "artifact"
        assert pd.Series(label_quality(typed, rec)).equals(pd.Series(q))
        typed.loc[3, "quality"] = None  # a missing quality compared as pd.NA: a raw TypeError; now refused in one line
        with pytest.raises(ValidationError, match=r"quality: expected one of ok, .* at row 3 \(1 rows like it\)"):
            label_quality(typed, rec)


def test_qualities_the_labels_never_hold_are_refused_not_left_uncounted():
    from bci_brake.validation import ValidationError

    rec = make_recording(duration_s=60.0)
    labels = _labels(rec, lambda t: (t > 30.0) & (t < 30.2), lambda t: np.full(t.size, 0.01))
    # every frame "OK": none was counted (n_frames 0) and nothing said why; FrameLabelDataset refuses the same table
    with pytest.raises(ValidationError, match=r"quality: expected one of ok, artifact, insufficient_context, "
                                              rf"outside_recording, got 'OK' at row 0 \({len(labels)} rows like it\)"):
        label_quality(labels.assign(quality="OK"), rec)
    odd = labels.assign(quality=np.where(labels.index == 5, " ok", labels["quality"]))
    with pytest.raises(ValidationError, match=r"got ' ok' at row 5 \(1 rows like it\)"):
        label_quality(odd, rec)


def test_frames_the_trainer_masks_are_not_counted():
    """A p_eeg of ±inf on an ok frame: FrameLabelDataset masks it (valid_eeg False), label_quality counted it,
    and its mean p and ECE came out inf."""
    from bci_brake.trainer_dataset import FrameLabelDataset

    rec = make_recording(duration_s=60.0)
    labels = _labels(rec, lambda t: (t > 30.0) & (t < 30.2), lambda t: np.full(t.size, 0.01))
    q = label_quality(labels.drop(index=[3, 4]), rec)
    bad = labels.assign(p_eeg=np.where(labels.index == 3, np.inf, np.where(labels.index == 4, -np.inf,
                                                                           labels["p_eeg"])))
    assert int(FrameLabelDataset(bad).valid_eeg.sum()) == len(labels) - 2
    assert pd.Series(label_quality(bad, rec)).equals(pd.Series(q))
