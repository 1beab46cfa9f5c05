"""Readers: MNE formats, BIDS, BNCI2016_002 and frame logs all produce the same Recording conventions."""

import shutil
import warnings
from pathlib import Path

import h5py
import mne
import numpy as np
import pandas as pd
import pytest
from mne_bids import BIDSPath, make_dataset_description, write_raw_bids

import bci_brake as bb
from bci_brake.channels import EEG_60
from bci_brake.io import read_frames, validate_frames
from bci_brake.io.bids import is_simulated
from bci_brake.recording import FRAME_COLUMNS
from bci_brake.validation import ChannelError, DataFormatError, ValidationError
from tests.io.bnci_fixture import CLAB, CZ_SINE_UV, write_bnci_mat

SFREQ = 200.0
N_TIMES = int(30 * SFREQ)
LEAD_BRAKE_S = np.array([4.0, 12.0, 21.0])
PRESS_S = LEAD_BRAKE_S + 0.6
EMG_S = LEAD_BRAKE_S + 0.45
# Neuroscan-style spellings plus extra cap electrodes, cerebellar and mastoid channels and aux channels.
CAP_NAMES = [n.upper() for n in EEG_60] + ["IZ", "AF7", "CB1", "CB2", "M1", "M2", "HEO", "VEO", "EMG", "brake"]
AUX_TYPES = {"HEO": "eog", "VEO": "eog", "EMG": "emg", "brake": "misc"}


def cap_raw(seed=0, typed=False):
    """A shuffled, upper-case 64-cap recording with pedal presses, EMG bursts and two kinds of annotations.

    With ``typed`` the aux channels carry their types (as a BIDS channels.tsv would); otherwise everything is
    ``eeg``, as in a Neuroscan export.
    """
    rng = np.random.default_rng(seed)
    names = list(rng.permutation(CAP_NAMES))
    t = np.arange(N_TIMES) / SFREQ
    data = rng.normal(0.0, 10e-6, (len(names), N_TIMES))
    data[names.index("CZ")] += 20e-6 * np.sin(2 * np.pi * 10 * t)
    data[names.index("brake")] = sum(((t >= p) & (t < p + 1.0)).astype(float) for p in PRESS_S)
    data[names.index("EMG")] += sum(rng.normal(0, 300e-6, N_TIMES) * ((t >= e) & (t < e + 0.3)) for e in EMG_S)
    types = [AUX_TYPES.get(n, "eeg") if typed else "eeg" for n in names]
    raw = mne.io.RawArray(data, mne.create_info(names, SFREQ, types), verbose="error")
    raw.set_annotations(
        mne.Annotations(
            onset=[*LEAD_BRAKE_S, 2.0],
            duration=[0.0, 0.0, 0.0, 0.5],
            description=["lead_brake"] * 3 + ["foo bar"],
        )
    )
    return raw


def _write(raw, folder, fmt):
    if fmt.startswith("fif"):
        path = folder / f"rec_raw.{fmt}"
        raw.save(path, overwrite=True, verbose="error")
    else:
        path = folder / f"rec.{fmt}"
        # channelwise EDF/BDF ranges: one range for all channels would quantise µV EEG by the 1 V pedal
        kw = {"physical_range": "channelwise"} if fmt in ("edf", "bdf") else {}
        mne.export.export_raw(path, raw, overwrite=True, verbose="error", **kw)
    return path


def _type_of(rec, name):
    return rec.raw.get_channel_types(picks=[name])[0]


FORMATS = ["fif", "fif.gz", "vhdr", "edf", "bdf", "set"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_reads_mne_formats_with_canonical_channels(tmp_path, fmt):
    raw = cap_raw()
    rec = bb.read_recording(_write(raw, tmp_path, fmt))

    assert set(rec.eeg_names) == set(EEG_60) | {"Iz", "AF7"}
    assert not {"CB1", "CB2"} & set(rec.raw.ch_names)
    assert {n: _type_of(rec, n) for n in ("M1", "M2", "hEOG", "vEOG", "EMG", "brake")} == {
        "M1": "misc", "M2": "misc", "hEOG": "eog", "vEOG": "eog", "EMG": "emg", "brake": "misc",
    }  # fmt: skip
    for name, canon in [("CZ", "Cz"), ("FPZ", "Fpz"), ("IZ", "Iz"), ("HEO", "hEOG"), ("brake", "brake")]:
        original = raw.get_data(picks=[name])[0]
        got = rec.raw.get_data(picks=[canon])[0]
        np.testing.assert_allclose(got, original, atol=2e-3 * np.ptp(original))
    eeg_std = rec.eeg_data().std(axis=1)
    assert np.all((eeg_std > 5e-6) & (eeg_std < 5e-5))  # volts, not µV
    loc = rec.raw.info["chs"][rec.raw.ch_names.index("CPz")]["loc"][:3]
    assert np.all(np.isfinite(loc)) and np.linalg.norm(loc) > 0.05
    assert rec.raw.get_data().dtype == np.float64


@pytest.mark.parametrize("fmt", FORMATS)
def test_mne_format_events_from_annotations_and_signals(tmp_path, fmt):
    rec = bb.read_recording(_write(cap_raw(), tmp_path, fmt))
    ev = rec.events
    assert list(ev.columns[:3]) == ["onset", "duration", "trial_type"]
    assert np.all(np.diff(ev["onset"]) >= 0)
    np.testing.assert_allclose(rec.events_of("lead_brake"), LEAD_BRAKE_S, atol=1 / SFREQ)
    np.testing.assert_allclose(rec.events_of("brake_onset"), PRESS_S, atol=1 / SFREQ)
    emg = rec.events_of("emg_onset")
    assert all(np.min(np.abs(emg - e)) < 0.05 for e in EMG_S)
    assert rec.meta["derived_events"] == ["brake_onset", "emg_onset"]
    other = ev[ev["trial_type"].str.endswith("foo bar")]  # BrainVision writes "Comment/foo bar": kept as is
    assert len(other) == 1 and other["duration"].iloc[0] == pytest.approx(0.5)


@pytest.mark.parametrize("fmt", ["fif", "edf"])
def test_mne_format_pedal_outside_the_unit_range_is_rescaled(tmp_path, fmt):
    """A brake pedal recorded in volts (0-5 V) is read as positions in [0, 1], as BNCI pedals are, so presses start
    where the pedal crosses a tenth of its travel, not a fiftieth."""
    raw = cap_raw()
    ramp = sum(np.clip((raw.times - p) / 0.2, 0, 1) * (raw.times < p + 1.0) for p in PRESS_S)
    raw.apply_function(lambda _: 5.0 * ramp, picks=["brake"])
    rec = bb.read_recording(_write(raw, tmp_path, fmt))
    brake = rec.aux("brake")
    assert brake.min() == 0.0 and brake.max() == pytest.approx(1.0)
    assert rec.meta["pedal_ranges"]["brake"] == pytest.approx((0.0, 5.0), abs=1e-3)
    np.testing.assert_allclose(rec.events_of("brake_onset"), PRESS_S + 0.02, atol=1 / SFREQ)


def test_markers_win_over_signal_derivation(tmp_path):
    raw = cap_raw()
    raw.set_annotations(raw.annotations + mne.Annotations([7.0], [0.0], ["brake_onset"]))
    rec = bb.read_recording(_write(raw, tmp_path, "fif"))
    np.testing.assert_allclose(rec.events_of("brake_onset"), [7.0])
    assert "brake_onset" not in rec.meta["derived_events"]


def test_neuroscan_cnt_dispatches_to_mne_reader(tmp_path, monkeypatch):
    # MNE cannot write .cnt files, so the reader is substituted: the test checks dispatch and conventions.
    calls = []

    def fake_read_raw_cnt(path, **kwargs):
        calls.append((path, kwargs))
        return cap_raw()

    monkeypatch.setattr(mne.io, "read_raw_cnt", fake_read_raw_cnt)
    path = tmp_path / "session.cnt"
    path.write_bytes(b"Version 3.0 placeholder")
    rec = bb.read_recording(path)
    assert calls == [(path, {"preload": True, "verbose": "error"})]
    assert len(rec.eeg_names) == 62 and "hEOG" in rec.raw.ch_names and "CB1" not in rec.raw.ch_names
    assert rec.subject == "session"


# --- errors -------------------------------------------------------------------------------------------------


def test_unknown_extension_lists_supported(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("hello")
    with pytest.raises(DataFormatError, match=r"notes\.txt: expected a recording with extension .*\.vhdr.*\.mat"):
        bb.read_recording(path)


def test_missing_file(tmp_path):
    with pytest.raises(DataFormatError, match="nope.edf: recording not found"):
        bb.read_recording(tmp_path / "nope.edf")


def test_directory_is_not_a_recording(tmp_path):
    with pytest.raises(DataFormatError, match="got a directory"):
        bb.read_recording(tmp_path)


@pytest.mark.parametrize("name", ["empty.edf", "empty.vhdr", "empty_raw.fif", "empty.mat"])
def test_empty_file(tmp_path, name):
    (tmp_path / name).write_bytes(b"")
    with pytest.raises(DataFormatError, match=f"{name}: .*empty file"):
        bb.read_recording(tmp_path / name)


def test_brainvision_marker_file_named_in_an_ansi_header_is_found(tmp_path):
    path = _write(cap_raw(), tmp_path, "vhdr")
    for ext in (".vhdr", ".vmrk", ".eeg"):  # a Latin-1 (Codepage=ANSI) header naming Müller.vmrk
        (tmp_path / f"rec{ext}").rename(tmp_path / f"Müller{ext}")
    header = (tmp_path / "Müller.vhdr").read_text(encoding="utf-8").replace("rec.", "Müller.")
    (tmp_path / "Müller.vhdr").write_bytes(header.replace("Codepage=UTF-8", "Codepage=ANSI").encode("latin-1"))
    marker = tmp_path / "Müller.vmrk"
    marker.write_text(marker.read_text(encoding="utf-8").replace("rec.", "Müller."), encoding="utf-8")
    assert path.name == "rec.vhdr"
    assert "lead_brake" in set(bb.read_recording(tmp_path / "Müller.vhdr").events.trial_type)


def test_brainvision_marker_file_in_a_subfolder_is_found(tmp_path):
    path = _write(cap_raw(), tmp_path, "vhdr")
    (tmp_path / "markers").mkdir()
    (tmp_path / "rec.vmrk").rename(tmp_path / "markers" / "rec.vmrk")  # MNE resolves it relative to the header
    path.write_text(path.read_text(encoding="utf-8").replace("MarkerFile=rec.vmrk", "MarkerFile=markers/rec.vmrk"),
                    encoding="utf-8")
    assert "lead_brake" in set(bb.read_recording(path).events.trial_type)


def test_brainvision_without_its_marker_file_is_refused(tmp_path):
    path = _write(cap_raw(), tmp_path, "vhdr")
    (tmp_path / "rec.vmrk").unlink()  # the header still names it: read, the recording would have no events
    with pytest.raises(DataFormatError, match=r"rec.vhdr: marker file rec.vmrk not found"):
        bb.read_recording(path)


def test_brainvision_header_with_a_stale_marker_file_name_reads_its_own_vmrk(tmp_path):
    path = _write(cap_raw(), tmp_path, "vhdr")  # a renamed file set whose header still names the old marker file
    path.write_text(path.read_text(encoding="utf-8").replace("MarkerFile=rec.vmrk", "MarkerFile=old.vmrk"),
                    encoding="utf-8")
    rec = bb.read_recording(path)  # MNE reads rec.vmrk; was refused for old.vmrk
    np.testing.assert_allclose(rec.events_of("lead_brake"), LEAD_BRAKE_S, atol=1 / SFREQ)
    (tmp_path / "rec.vmrk").unlink()
    with pytest.raises(DataFormatError, match=r"rec.vhdr: marker file old.vmrk not found"):
        bb.read_recording(path)


def test_brainvision_header_naming_no_marker_file_reads_without_markers(tmp_path):
    path = _write(cap_raw(), tmp_path, "vhdr")
    (tmp_path / "rec.vmrk").unlink()  # an empty MarkerFile= names none, as a header without the line: MNE reads none
    path.write_text(path.read_text(encoding="utf-8").replace("MarkerFile=rec.vmrk", "MarkerFile="), encoding="utf-8")
    rec = bb.read_recording(path)  # was refused for a "marker file" named by the next header line
    assert "lead_brake" not in set(rec.events.trial_type)
    np.testing.assert_allclose(rec.events_of("brake_onset"), PRESS_S, atol=1 / SFREQ)


@pytest.mark.parametrize(
    ("fmt", "data_name"),
    [("edf", "rec.edf"), ("bdf", "rec.bdf"), ("vhdr", "rec.eeg"), ("fif", "rec_raw.fif"), ("set", "rec.set")],
)
def test_truncated_file(tmp_path, fmt, data_name):
    path = _write(cap_raw(), tmp_path, fmt)
    data = tmp_path / data_name
    content = data.read_bytes()
    data.write_bytes(content[: len(content) // 2 + 1])  # cut in half, mid-sample
    with pytest.raises(DataFormatError, match=path.name):
        bb.read_recording(path)


def test_vectorized_brainvision_of_another_length_than_its_header_is_refused(tmp_path):
    path = _write(cap_raw(), tmp_path, "vhdr")  # float32, multiplexed
    header = path.read_text(encoding="utf-8")
    n_channels = int(header.split("NumberOfChannels=")[1].split()[0])
    data = tmp_path / "rec.eeg"
    samples = np.frombuffer(data.read_bytes(), "<f4").reshape(-1, n_channels)
    data.write_bytes(samples.T.tobytes())  # one channel after the other
    path.write_text(header.replace("DataOrientation=MULTIPLEXED", f"DataOrientation=VECTORIZED\nDataPoints={N_TIMES}"),
                    encoding="utf-8")
    rec = bb.read_recording(path)
    np.testing.assert_allclose(rec.events_of("brake_onset"), PRESS_S, atol=1 / SFREQ)
    data.write_bytes(samples.T[:, :-1000].tobytes())  # 1000 samples short, a whole number of sample frames
    # MNE would read each later channel from the one before it, shifted
    with pytest.raises(DataFormatError, match=f"rec.vhdr: truncated data file rec.eeg: expected "
                       f"{N_TIMES * n_channels * 4} bytes for DataPoints={N_TIMES} of {n_channels} vectorized channels"):
        bb.read_recording(path)


def test_no_eeg_channels(tmp_path):
    info = mne.create_info(["brake", "EMG", "HEO"], SFREQ, "misc")
    raw = mne.io.RawArray(np.zeros((3, 400)), info, verbose="error")
    with pytest.raises(ChannelError, match="expected EEG channels"):
        bb.read_recording(_write(raw, tmp_path, "fif"))


def test_electrodes_the_file_types_otherwise_are_named_as_the_cause(tmp_path):
    path = _write(cap_raw(), tmp_path, "vhdr")
    # the Greek mu (U+03BC) instead of the micro sign: MNE types those channels misc, not volts
    path.write_text(path.read_text(encoding="utf-8").replace("\u00b5V", "\u03bcV"), encoding="utf-8")
    with pytest.raises(ChannelError, match=r"expected EEG channels, got none: 62 channels with 10-05 names "
                       r"\(\w+, \w+, \w+, \.\.\.\) are typed misc by the file"):
        bb.read_recording(path)  # said the channels had no 10-05 names


def test_duplicate_names_after_canonicalisation(tmp_path):
    raw = mne.io.RawArray(np.zeros((3, 400)), mne.create_info(["Fp1", "FP1", "Cz"], SFREQ, "eeg"), verbose="error")
    with pytest.raises(ChannelError, match="duplicates Fp1"):
        bb.read_recording(_write(raw, tmp_path, "fif"))


def test_a_label_repeated_in_the_file_is_refused(tmp_path):
    names = ["Fp1", "Fp2", "Cz", "Pz"]
    raw = mne.io.RawArray(np.random.default_rng(0).normal(0, 1e-5, (4, 800)), mne.create_info(names, SFREQ, "eeg"),
                          verbose="error")
    path = _write(raw, tmp_path, "edf")
    content = bytearray(path.read_bytes())
    content[256 + 16 : 256 + 32] = b"Fp1".ljust(16)  # the EDF label of Fp2 (16 bytes per channel after 256)
    path.write_bytes(bytes(content))
    with pytest.raises(ChannelError, match="expected unique names, got duplicates Fp1 .read as Fp1-0, Fp1-1"):
        bb.read_recording(path)
    content[256 + 16 : 256 + 32] = b"AUX1".ljust(16)  # a repeated label that is no electrode stays misc
    content[256 + 48 : 256 + 64] = b"AUX1".ljust(16)
    path.write_bytes(bytes(content))
    rec = bb.read_recording(path)
    assert rec.eeg_names == ["Fp1", "Cz"] and {"AUX1-0", "AUX1-1"} <= set(rec.raw.ch_names)


def test_read_dataset_errors(tmp_path):
    with pytest.raises(DataFormatError, match="not found"):
        bb.read_dataset(tmp_path / "missing")
    with pytest.raises(DataFormatError, match="expected a BIDS root"):
        bb.read_dataset(tmp_path)


def test_read_dataset_single_file(tmp_path):
    path = _write(cap_raw(), tmp_path, "fif")
    (rec,) = bb.read_dataset(path)
    assert rec.subject == "rec_raw"
    with pytest.raises(ValidationError, match="expected some of rec_raw, got unknown 01"):
        bb.read_dataset(path, subjects="01")


# --- BIDS ---------------------------------------------------------------------------------------------------


def _frames(n=300, seed=0):
    rng = np.random.default_rng(seed)
    return pd.DataFrame(
        {
            "frame": np.arange(n),
            "t_sim": np.arange(n) / 10.0,
            "brake": rng.uniform(0, 1, n).round(3),
            "throttle": rng.uniform(0, 1, n).round(3),
            "steer": rng.uniform(-1, 1, n).round(3),
            "speed": rng.uniform(20, 30, n).round(3),
            "lead_brake_light": (rng.uniform(0, 1, n) > 0.9).astype(int),
            "trigger": np.zeros(n, dtype=int),
        }
    )


@pytest.fixture(scope="module")
def bids_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("bids")
    for subject, session in [("01", None), ("02", "1")]:
        raw = cap_raw(seed=int(subject), typed=True)
        raw.info["bads"] = ["FPZ"]
        raw.info["line_freq"] = 50.0
        bids_path = BIDSPath(subject=subject, session=session, task="drive", datatype="eeg", root=root)
        with warnings.catch_warnings():  # pybv: the pedal's "n/a" unit is outside the BrainVision spec
            warnings.simplefilter("ignore", UserWarning)
            write_raw_bids(raw, bids_path, format="BrainVision", allow_preload=True, overwrite=True, verbose="error")
        beh = bids_path.directory.parent / "beh"
        beh.mkdir()
        stem = bids_path.copy().update(datatype=None, suffix=None, extension=None).basename
        _frames(seed=int(subject)).to_csv(beh / f"{stem}_frames.tsv", sep="\t", index=False)
    make_dataset_description(
        path=root, name="io test", generated_by=[{"Name": "bci-brake simulate", "Version": "0.1.0"}], overwrite=True
    )
    return root


def test_read_bids_dataset(bids_root):
    recs = bb.read_dataset(bids_root)
    assert [(r.subject, r.session) for r in recs] == [("01", None), ("02", "1")]
    for rec in recs:
        assert rec.simulated
        assert set(rec.eeg_names) == set(EEG_60) | {"Iz", "AF7"}
        assert _type_of(rec, "hEOG") == "eog" and _type_of(rec, "EMG") == "emg" and _type_of(rec, "M1") == "misc"
        assert rec.raw.info["bads"] == ["Fpz"]
        pd.testing.assert_frame_equal(rec.frames, _frames(seed=int(rec.subject)), check_dtype=False)
        np.testing.assert_allclose(rec.events_of("lead_brake"), LEAD_BRAKE_S, atol=1 / SFREQ)
        np.testing.assert_allclose(rec.events_of("brake_onset"), PRESS_S, atol=1 / SFREQ)
        assert rec.meta["task"] == "drive"
    cz = cap_raw(seed=1).get_data(picks=["CZ"])[0]
    np.testing.assert_allclose(recs[0].raw.get_data(picks=["Cz"])[0], cz, atol=1e-7)


@pytest.mark.parametrize(("kwargs", "subjects"), [
    ({"subjects": "sub-02"}, ["02"]),
    ({"subjects": ["01"]}, ["01"]),
    ({"exclude_subjects": "01"}, ["02"]),
    ({"subjects": "01,02", "exclude_subjects": ["sub-02"]}, ["01"]),
])  # fmt: skip
def test_bids_subject_filters(bids_root, kwargs, subjects):
    assert [r.subject for r in bb.read_dataset(bids_root, **kwargs)] == subjects


def test_bids_unknown_subject_lists_available(bids_root):
    with pytest.raises(ValidationError, match="expected some of 01, 02, got unknown 03"):
        bb.read_dataset(bids_root, subjects=["03"])
    with pytest.raises(ValidationError, match="none after excluding 01, 02"):
        bb.read_dataset(bids_root, exclude_subjects="01,02")


def test_a_subject_asked_for_without_eeg_is_named(bids_root, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(bids_root, root)
    shutil.rmtree(root / "sub-02" / "ses-1" / "eeg")  # only its frame log is left
    with pytest.raises(DataFormatError, match="expected EEG recordings for every subject asked for, got none for 02"):
        bb.read_dataset(root, subjects="01,02")  # read sub-01 alone, without a word
    assert [r.subject for r in bb.read_dataset(root)] == ["01"]  # not asked for by name: the others are read


def test_a_data_file_without_its_header_is_named(bids_root, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(bids_root, root)
    (root / "sub-02" / "ses-1" / "eeg" / "sub-02_ses-1_task-drive_eeg.vhdr").unlink()
    with pytest.raises(DataFormatError, match="sub-02_ses-1_task-drive_eeg.eeg: expected its header "
                       "sub-02_ses-1_task-drive_eeg.vhdr beside it, got none"):
        bb.read_dataset(root)  # sub-01 alone was read, without a word
    assert [r.subject for r in bb.read_dataset(root, exclude_subjects="02")] == ["01"]
    # a header that is a link to nothing (a dataset whose files are not all fetched) is named as one
    (root / "sub-02" / "ses-1" / "eeg" / "sub-02_ses-1_task-drive_eeg.vhdr").symlink_to(tmp_path / "not-fetched")
    with pytest.raises(DataFormatError, match="sub-02_ses-1_task-drive_eeg.vhdr beside it, got a broken link"):
        bb.read_dataset(root)


def test_a_recording_with_an_upper_case_extension_is_named(bids_root, tmp_path):
    # mne-bids finds recordings by their lower-case extension: sub-02 was left out of the dataset without a word,
    # and a .vhdr spelled .VHDR was blamed on a missing header
    root = tmp_path / "ds"
    shutil.copytree(bids_root, root)
    eeg = root / "sub-02" / "ses-1" / "eeg"
    (eeg / "sub-02_ses-1_task-drive_eeg.vhdr").rename(eeg / "sub-02_ses-1_task-drive_eeg.VHDR")
    with pytest.raises(DataFormatError, match=r"sub-02_ses-1_task-drive_eeg.VHDR: expected the extension \.vhdr, as "
                       r"BIDS spells it, got \.VHDR \(sub-02's recording would be left out\)"):
        bb.read_dataset(root)
    for suffix in (".eeg", ".vmrk"):  # all three in upper case: the .EEG sorts first, and was blamed on its header
        (eeg / f"sub-02_ses-1_task-drive_eeg{suffix}").rename(eeg / f"sub-02_ses-1_task-drive_eeg{suffix.upper()}")
    with pytest.raises(DataFormatError, match=r"sub-02_ses-1_task-drive_eeg.VHDR: expected the extension \.vhdr"):
        bb.read_dataset(root)
    assert [r.subject for r in bb.read_dataset(root, exclude_subjects="02")] == ["01"]


def test_read_recording_inside_bids_uses_sidecars(bids_root):
    path = bids_root / "sub-02" / "ses-1" / "eeg" / "sub-02_ses-1_task-drive_eeg.vhdr"
    rec = bb.read_recording(path)
    assert (rec.subject, rec.session, rec.simulated) == ("02", "1", True)
    assert rec.frames is not None and len(rec.frames) == 300
    assert rec.raw.info["bads"] == ["Fpz"]


def test_a_bids_file_named_from_its_own_folder_is_read(bids_root, monkeypatch):
    # `bci-brake align sub-01_task-drive_eeg.vhdr ...` typed inside sub-01/eeg/: no parent folder in the name
    monkeypatch.chdir(bids_root / "sub-01" / "eeg")
    for name in ("sub-01_task-drive_eeg.vhdr", "./sub-01_task-drive_eeg.vhdr"):
        rec = bb.read_recording(name)
        assert rec.subject == "01" and rec.frames is not None and rec.raw.info["bads"] == ["Fpz"]


def test_symlinked_bids_files_keep_their_dataset(bids_root, tmp_path):
    # DataLad / git-annex: every file is a link into an object store outside sub-XX/
    root = tmp_path / "ds"
    shutil.copytree(bids_root, root)
    store = tmp_path / "annex"
    store.mkdir()
    for i, f in enumerate(sorted((root / "sub-01" / "eeg").iterdir())):
        target = store / f"MD5E-s{i}--{i:032x}{f.suffix}"
        f.rename(target)
        f.symlink_to(target)
    rec = bb.read_recording(root / "sub-01" / "eeg" / "sub-01_task-drive_eeg.vhdr")
    assert rec.subject == "01" and rec.simulated and rec.frames is not None
    assert rec.raw.info["bads"] == ["Fpz"]
    np.testing.assert_allclose(rec.events_of("lead_brake"), LEAD_BRAKE_S, atol=1 / SFREQ)


@pytest.mark.parametrize(("onset", "shown"), [("n/a", "'n/a'"), ("", "''")])
def test_events_tsv_onset_must_be_a_number(bids_root, tmp_path, onset, shown):
    root = tmp_path / "ds"
    shutil.copytree(bids_root, root)
    events = root / "sub-01" / "eeg" / "sub-01_task-drive_events.tsv"
    lines = events.read_text().splitlines()
    lines[1] = onset + lines[1][lines[1].index("\t"):]
    events.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError, match=f"expected a number of seconds in every onset.*got {shown} in row 1"):
        bb.read_recording(events.with_name("sub-01_task-drive_eeg.vhdr"))


def test_events_tsv_trial_types_behind_a_marker_type_are_read_like_the_source_file(bids_root, tmp_path):
    # mne-bids copies a converted BrainVision file's descriptions (Comment/lead_brake) into trial_type
    root = tmp_path / "ds"
    shutil.copytree(bids_root, root)
    events = root / "sub-01" / "eeg" / "sub-01_task-drive_events.tsv"
    df = pd.read_csv(events, sep="\t")
    df["trial_type"] = "Comment/" + df["trial_type"]
    df.to_csv(events, sep="\t", index=False)
    rec = bb.read_recording(events.with_name("sub-01_task-drive_eeg.vhdr"))
    np.testing.assert_allclose(rec.events_of("lead_brake"), LEAD_BRAKE_S, atol=1 / SFREQ)
    assert "Comment/foo bar" in set(rec.events["trial_type"])  # no trial type: kept as it is

def test_bids_brainvision_without_marker_file_needs_its_events_tsv(bids_root, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(bids_root, root)
    eeg = root / "sub-01" / "eeg"
    (eeg / "sub-01_task-drive_eeg.vmrk").unlink()
    rec = bb.read_recording(eeg / "sub-01_task-drive_eeg.vhdr")  # the events come from events.tsv
    np.testing.assert_allclose(rec.events_of("lead_brake"), LEAD_BRAKE_S, atol=1 / SFREQ)
    (eeg / "sub-01_task-drive_events.tsv").unlink()  # now nothing holds the markers: read without them before
    with pytest.raises(DataFormatError, match="marker file sub-01_task-drive_eeg.vmrk not found: expected it beside "
                       "the header, or sub-01_task-drive_events.tsv"):
        bb.read_dataset(root, subjects="01")

def test_simulated_flag_needs_generator_name(tmp_path):
    (tmp_path / "dataset_description.json").write_text('{"Name": "x", "GeneratedBy": [{"Name": "other"}]}')
    assert not is_simulated(tmp_path)
    (tmp_path / "dataset_description.json").write_text('{"GeneratedBy": {"Name": "lab script"}}')  # not a list
    assert not is_simulated(tmp_path)  # names no simulator; the dataset still reads
    (tmp_path / "dataset_description.json").write_text("[]")
    with pytest.raises(DataFormatError, match="expected a JSON object .*got a list"):
        is_simulated(tmp_path)


def test_bids_labels_sort_by_number_then_as_text():
    from bci_brake.io.bids import natural_key

    assert sorted(["10", "b", "2", "²", None, "1"], key=natural_key) == ["1", "2", "10", None, "b", "²"]


def _bids_runs(root, entities: list[dict]) -> None:
    """One BrainVision recording of sub-01 per entity set, each with its own frame log (speed = its position)."""
    raw = cap_raw(typed=True)
    for i, ents in enumerate(entities):
        bids_path = BIDSPath(subject="01", task="drive", datatype="eeg", root=root, **ents)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            write_raw_bids(raw, bids_path, format="BrainVision", allow_preload=True, overwrite=True, verbose="error")
        beh = bids_path.directory.parent / "beh"
        beh.mkdir(exist_ok=True)
        stem = bids_path.copy().update(datatype=None, suffix=None, extension=None).basename
        _frames(n=5).assign(speed=float(i)).to_csv(beh / f"{stem}_frames.tsv", sep="\t", index=False)


def test_bids_runs_in_numeric_order_each_with_its_own_frame_log(tmp_path):
    _bids_runs(tmp_path, [{"run": 10}, {"run": 2}, {"run": 1}])
    recs = bb.read_dataset(tmp_path)
    assert [r.key for r in recs] == ["sub-01_run-1", "sub-01_run-2", "sub-01_run-10"]
    assert [r.frames["speed"].iloc[0] for r in recs] == [2.0, 1.0, 0.0]


def test_bids_frame_log_of_the_same_run_index_written_with_other_zero_padding(tmp_path):
    """BIDS run entities are indices: a frame log named run-01 belongs to the recording named run-1."""
    _bids_runs(tmp_path, [{"run": 1}, {"run": 2}])
    beh = tmp_path / "sub-01" / "beh"
    for n in (1, 2):
        (beh / f"sub-01_task-drive_run-{n}_frames.tsv").rename(beh / f"sub-01_task-drive_run-0{n}_frames.tsv")
    recs = bb.read_dataset(tmp_path)
    assert [r.frames["speed"].iloc[0] for r in recs] == [0.0, 1.0]  # each found (none was attached before)


def test_a_split_fif_recording_is_read_once_with_its_events_tsv(tmp_path):
    raw = mne.concatenate_raws([cap_raw(typed=True) for _ in range(3)])  # 90 s
    eeg = tmp_path / "sub-01" / "eeg"
    eeg.mkdir(parents=True)
    (tmp_path / "dataset_description.json").write_text('{"Name": "split", "BIDSVersion": "1.8.0"}')
    raw.save(eeg / "sub-01_task-drive_eeg.fif", split_size="3MB", split_naming="bids", verbose="error")
    assert len(list(eeg.glob("*_split-*_eeg.fif"))) == 3
    (eeg / "sub-01_task-drive_events.tsv").write_text("onset\tduration\ttrial_type\tnote\n7.5\t0\tlead_brake\tx\n")
    (rec,) = bb.read_dataset(tmp_path)  # each later part was read again as the tail of the first
    assert Path(rec.source).name == "sub-01_task-drive_split-01_eeg.fif" and rec.raw.n_times == 3 * N_TIMES
    assert list(rec.events_of("lead_brake")) == [7.5] and list(rec.events["note"].dropna()) == ["x"]


def test_a_bids_recording_in_two_formats_is_refused(bids_root, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(bids_root, root)
    eeg = root / "sub-01" / "eeg"
    raw = mne.io.read_raw_brainvision(eeg / "sub-01_task-drive_eeg.vhdr", preload=True, verbose="error")
    mne.export.export_raw(eeg / "sub-01_task-drive_eeg.edf", raw, physical_range="channelwise", verbose="error")
    with pytest.raises(DataFormatError, match="sub-01/eeg: expected one EEG data file per recording, got "
                       "sub-01_task-drive_eeg.edf and sub-01_task-drive_eeg.vhdr"):
        bb.read_dataset(root)  # read as two recordings of sub-01, one the copy of the other
    assert bb.read_recording(eeg / "sub-01_task-drive_eeg.edf").subject == "01"  # one file, named: read


def test_bids_frame_log_copies_in_csv_or_parquet_are_read(tmp_path):
    _bids_runs(tmp_path, [{"run": 1}, {"run": 2}])
    beh = tmp_path / "sub-01" / "beh"
    log = beh / "sub-01_task-drive_run-1_frames.tsv"
    pd.read_csv(log, sep="\t").to_parquet(log.with_suffix(".parquet"))  # was ignored: run 1 had no frame log
    log.unlink()
    pd.read_csv(beh / "sub-01_task-drive_run-2_frames.tsv", sep="\t").assign(speed=9.0).to_csv(
        beh / "sub-01_task-drive_run-2_frames.csv", index=False)  # a copy beside the .tsv: the .tsv wins
    (beh / "sub-01_task-drive_run-1_frames.csv").mkdir()  # a folder named like a log (as Spark writes) is none
    recs = bb.read_dataset(tmp_path)
    assert [r.frames["speed"].iloc[0] for r in recs] == [0.0, 1.0]
    (beh / "sub-01_task-drive_run-1_frames.parquet").unlink()  # the folder alone: refused as the reader says
    with pytest.raises(DataFormatError, match="run-1_frames.csv: expected a frame log file, got a folder"):
        bb.read_dataset(tmp_path)


def test_bids_frame_log_of_the_same_acquisition(tmp_path):
    _bids_runs(tmp_path, [{"acquisition": "front"}, {"acquisition": "rear"}])
    recs = bb.read_dataset(tmp_path)
    assert [Path(r.source).name.split("_")[2] for r in recs] == ["acq-front", "acq-rear"]
    assert [r.frames["speed"].iloc[0] for r in recs] == [0.0, 1.0]


# --- BNCI2016_002 -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bnci_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bnci")
    truth = {
        "VPae": write_bnci_mat(folder / "VPae.mat", seed=0),
        "VPbad": write_bnci_mat(folder / "VPbad.mat", seed=1, pedal_max=100.0),
    }
    return folder, truth


def test_bnci_fixture_has_real_layout(bnci_dir):
    folder, _ = bnci_dir
    assert (folder / "VPae.mat").read_bytes()[:19] == b"MATLAB 7.3 MAT-file"
    with h5py.File(folder / "VPae.mat") as f:
        assert f["cnt/x"].shape[0] == 69 and f["mrk/y"].shape[1] == 5
        assert f["cnt/clab"].dtype == h5py.ref_dtype


def test_reads_bnci(bnci_dir):
    folder, truth = bnci_dir
    rec = bb.read_recording(folder / "VPae.mat")
    t = truth["VPae"]
    assert rec.subject == "VPae" and rec.sfreq == 200.0
    assert len(rec.eeg_names) == 59 and {"P9", "P10"} <= set(rec.eeg_names)
    types = dict(zip(rec.raw.ch_names, rec.raw.get_channel_types()))
    assert (types["vEOG"], types["hEOG"], types["EMG"]) == ("eog", "eog", "emg")
    assert all(types[n] == "misc" for n in CLAB[62:])
    # orientation and µV → V: every EEG row equals the stored row scaled by 1e-6
    for name in ("Fp1", "Cz", "O2"):
        np.testing.assert_allclose(rec.raw.get_data(picks=[name])[0], t["x_uv"][CLAB.index(name)] * 1e-6)
    assert rec.raw.get_data(picks=["Cz"]).std() == pytest.approx(np.hypot(10, CZ_SINE_UV / np.sqrt(2)) * 1e-6, rel=0.05)
    np.testing.assert_allclose(rec.raw.get_data(picks=["dist_to_lead"])[0], t["x_uv"][CLAB.index("dist_to_lead")])
    np.testing.assert_allclose(rec.events_of("lead_brake"), t["car_brake_s"])
    np.testing.assert_allclose(rec.events_of("emg_onset"), t["react_emg_s"])
    np.testing.assert_allclose(rec.events_of("collision"), t["collision_s"])
    np.testing.assert_allclose(rec.events_of("car_normal"), t["car_normal_s"])
    np.testing.assert_allclose(rec.events_of("brake_onset"), t["pedal_s"], atol=1 / SFREQ)
    assert rec.meta["derived_events"] == ["brake_onset"]
    lead = rec.events[rec.events["trial_type"] == "lead_brake"]
    np.testing.assert_allclose(lead["rt_s"], t["rt_ms"] / 1000)
    loc = rec.raw.info["chs"][rec.raw.ch_names.index("Cz")]["loc"][:3]
    assert np.linalg.norm(loc) > 0.05


def test_bnci_pedals_rescaled_to_unit_range(bnci_dir):
    folder, truth = bnci_dir
    rec = bb.read_recording(folder / "VPbad.mat")
    brake = rec.aux("brake")
    assert brake.min() == 0.0 and brake.max() == 1.0
    assert rec.meta["pedal_ranges"]["brake"] == (0.0, 100.0)
    np.testing.assert_allclose(rec.events_of("brake_onset"), truth["VPbad"]["pedal_s"], atol=1 / SFREQ)


def test_bnci_folder_dataset(bnci_dir):
    folder, _ = bnci_dir
    assert [r.subject for r in bb.read_dataset(folder)] == ["VPae", "VPbad"]
    assert [r.subject for r in bb.read_dataset(folder, subjects="VPbad")] == ["VPbad"]
    with pytest.raises(ValidationError, match="expected some of VPae, VPbad, got unknown VPxx"):
        bb.read_dataset(folder, subjects="VPxx")


def test_bnci_folder_reads_in_its_own_order_with_any_case_of_extension(bnci_dir, tmp_path):
    folder, _ = bnci_dir
    assert [r.subject for r in bb.read_dataset(folder, subjects="VPbad,VPae")] == ["VPae", "VPbad"]
    shutil.copy(folder / "VPae.mat", tmp_path / "VPup.MAT")
    assert [r.subject for r in bb.read_dataset(tmp_path)] == ["VPup"]


@pytest.mark.parametrize("fs", [0.0, -200.0, np.nan])
def test_bnci_sampling_rate_must_be_a_positive_number(tmp_path, fs):
    path = tmp_path / "VPfs.mat"
    write_bnci_mat(path, n_samples=2000)
    with h5py.File(path, "r+") as f:
        f["cnt/fs"][...] = fs
    with pytest.raises(DataFormatError, match="VPfs.mat: expected a positive finite sampling rate in cnt/fs, got"):
        bb.read_recording(path)


def test_bnci_marker_time_must_be_finite(tmp_path):
    # a NaN car_brake was kept as an event and dropped every normal-driving instant after the last marker
    path = tmp_path / "VPnan.mat"
    write_bnci_mat(path, n_samples=2000)
    with h5py.File(path, "r+") as f:
        times = f["mrk/time"][...]
        times.flat[1] = np.nan
        f["mrk/time"][...] = times
    with pytest.raises(DataFormatError, match=r"VPnan.mat: expected a finite time in ms for every marker in mrk/time, "
                                              r"got nan for marker 2 \(1 such markers\)"):
        bb.read_recording(path)


def test_bnci_reaction_times_of_another_length_are_refused(tmp_path):
    # rt_s was left out of the events without a word
    path = tmp_path / "VPrt.mat"
    write_bnci_mat(path, n_samples=2000)
    with h5py.File(path, "r+") as f:
        react = f["mrk/event/react"][...]
        del f["mrk/event/react"]
        f["mrk/event"].create_dataset("react", data=react[..., :-1])
    with pytest.raises(DataFormatError, match=r"VPrt.mat: expected 5 values in mrk/event/react \(one per marker\), "
                                              "got 4"):
        bb.read_recording(path)
    with h5py.File(path, "r+") as f:  # MATLAB v7.3's empty field: its two dimensions, flagged, no reaction times
        del f["mrk/event/react"]
        f["mrk/event"].create_dataset("react", data=np.zeros(2, np.uint64)).attrs["MATLAB_empty"] = np.uint8(1)
    assert "rt_s" not in bb.read_recording(path).events


def test_bnci_repeated_channel_label_is_refused(tmp_path):
    path = tmp_path / "VPdup.mat"
    write_bnci_mat(path, n_samples=2000)
    with h5py.File(path, "r+") as f:
        fp1, fp2 = (f[f["cnt/clab"][CLAB.index(n), 0]] for n in ("Fp1", "Fp2"))
        fp2[...] = fp1[...]
    with pytest.raises(ChannelError, match=r"VPdup.mat channels \(cnt/clab\): expected unique names, got "
                                           "duplicates Fp1"):
        bb.read_recording(path)


def test_bnci_truncated(bnci_dir, tmp_path):
    folder, _ = bnci_dir
    content = (folder / "VPae.mat").read_bytes()
    path = tmp_path / "VPcut.mat"
    path.write_bytes(content[: len(content) // 2])
    with pytest.raises(DataFormatError, match="VPcut.mat: cannot read BNCI2016_002 file, truncated or corrupt"):
        bb.read_recording(path)


def test_bnci_not_hdf5(tmp_path):
    path = tmp_path / "VPtext.mat"
    path.write_text("not a MATLAB file")
    with pytest.raises(DataFormatError, match="VPtext.mat: expected a MATLAB v7.3 .* got a non-HDF5 file"):
        bb.read_recording(path)


def test_bnci_matlab_v5(tmp_path):
    from scipy.io import savemat

    path = tmp_path / "VPold.mat"
    savemat(path, {"x": np.zeros((2, 2))})
    with pytest.raises(DataFormatError, match="got a MATLAB v5/v7 MAT-file"):
        bb.read_recording(path)


def test_bnci_other_hdf5_layout(tmp_path):
    path = tmp_path / "VPother.mat"
    with h5py.File(path, "w") as f:
        f["data"] = np.zeros(3)
    with pytest.raises(DataFormatError, match="expected the BNCI2016_002 layout .* got no cnt/clab"):
        bb.read_recording(path)


# --- frame logs ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", [".tsv", ".csv", ".parquet"])
def test_read_frames_formats(tmp_path, ext):
    frames = _frames(50)
    frames["note"] = "x"
    shuffled = frames.sample(frac=1.0, random_state=0)
    path = tmp_path / f"log{ext}"
    if ext == ".parquet":
        shuffled.to_parquet(path)
    else:
        shuffled.to_csv(path, sep="\t" if ext == ".tsv" else ",", index=False)
    got = read_frames(path)
    pd.testing.assert_frame_equal(got, frames, check_dtype=False)
    assert got["frame"].dtype == np.int64 and got["t_sim"].dtype == np.float64


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda f: f.drop(columns=["trigger"]), "missing trigger"),
        (lambda f: f.assign(brake=f["brake"] * 100), r"expected brake in \[0, 1\]"),
        (lambda f: f.assign(frame=np.r_[0, 0, np.arange(2, len(f))]), "duplicate frame 0"),
        (lambda f: f.assign(t_sim=f["t_sim"][::-1].to_numpy()), "t_sim non-decreasing"),
        (lambda f: f.assign(speed=["fast"] * len(f)), "expected numeric speed, got 'fast'"),
        (lambda f: f.iloc[:0], "expected at least one frame"),
        (lambda f: pd.concat([f, f[["t_sim"]]], axis=1), "expected unique column names, got t_sim more than once"),
        (lambda f: f.assign(t_sim=pd.Timestamp("2026-01-01") + pd.to_timedelta(f["t_sim"], unit="s")),
         "expected t_sim in seconds, got date-times"),
    ],
)
def test_validate_frames_errors(change, message):
    with pytest.raises(ValidationError, match=message):
        validate_frames(change(_frames(10)))


def test_frame_times_as_durations_are_read_as_seconds(tmp_path):
    frames = _frames(20)
    path = tmp_path / "log.parquet"
    frames.assign(t_sim=pd.to_timedelta(frames["t_sim"], unit="s")).to_parquet(path)
    np.testing.assert_allclose(read_frames(path)["t_sim"], frames["t_sim"])
    for unit in ("ns", "ms"):  # Arrow-backed durations (kept so by pandas' parquet metadata): ns, or NaN for ms
        stamps = pd.to_timedelta(frames["t_sim"], unit="s").astype(f"duration[{unit}][pyarrow]")
        frames.assign(t_sim=stamps).to_parquet(path)
        np.testing.assert_allclose(read_frames(path)["t_sim"], frames["t_sim"])


def test_read_frames_file_errors(tmp_path):
    with pytest.raises(DataFormatError, match="expected a frame log with extension"):
        read_frames(tmp_path / "log.json")
    with pytest.raises(DataFormatError, match="frame log not found"):
        read_frames(tmp_path / "log.tsv")
    (tmp_path / "empty.tsv").write_text("")
    with pytest.raises(DataFormatError, match="empty file"):
        read_frames(tmp_path / "empty.tsv")


# --- the simulated cohort -----------------------------------------------------------------------------------


def test_read_simulated_cohort(request):
    try:
        root = request.getfixturevalue("sim_dataset")
    except pytest.FixtureLookupError:
        pytest.skip("sim_dataset fixture not available")
    root = root[0] if isinstance(root, (list, tuple)) else root
    recs = bb.read_dataset(root)
    assert recs
    for rec in recs:
        assert rec.simulated
        assert sorted(rec.eeg_names) == sorted(EEG_60)
        assert rec.frames is not None and set(FRAME_COLUMNS) <= set(rec.frames.columns)


def test_copy_of_bids_file_outside_its_dataset_reads_as_plain_file(bids_root, tmp_path):
    # below some other dataset's root, but not at ROOT/sub-01/eeg/: not a BIDS file of that dataset
    (tmp_path / "dataset_description.json").write_text('{"Name": "other", "BIDSVersion": "1.9.0"}')
    stash = tmp_path / "stash"
    stash.mkdir()
    for f in (bids_root / "sub-01" / "eeg").glob("sub-01_task-drive_eeg.*"):
        shutil.copy(f, stash / f.name)
    rec = bb.read_recording(stash / "sub-01_task-drive_eeg.vhdr")
    assert rec.subject == "01" and rec.frames is None and not rec.simulated
    # without events.tsv only the BrainVision marker codes remain, kept as they are
    np.testing.assert_allclose(rec.events_of("Stimulus/S  2"), LEAD_BRAKE_S, atol=1 / SFREQ)
    assert "lead_brake" not in set(rec.events["trial_type"])
