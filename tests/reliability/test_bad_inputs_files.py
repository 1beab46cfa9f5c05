"""Bad-input matrix of the file boundary: recordings, BIDS datasets, frame logs, model bundles and registries.

Every case raises a :class:`~bci_brake.validation.BciBrakeError` (never a parser's own exception) whose message
names the file and what was expected, on one line (the CLI prints it as is). Readers' happy paths and format
details live in ``tests/io/test_readers.py``; this is the systematic table of what can go wrong.
"""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import mne
import numpy as np
import pandas as pd
import pytest

import bci_brake as bb
from bci_brake.bundle import load_model, resolve, save_to_registry
from bci_brake.io import read_frames
from bci_brake.recording import FRAME_COLUMNS
from bci_brake.validation import BciBrakeError, DataFormatError, ModelError, ValidationError
from tests.helpers import make_recording

from .conftest import flip_byte

RNG = np.random.default_rng(7)
GARBAGE = RNG.bytes(4096)


def assert_clear(exc: BaseException, *fragments: str) -> None:
    message = str(exc)
    assert isinstance(exc, BciBrakeError), f"{type(exc).__name__}: {message}"
    assert "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, message


# -- recordings -------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def good_files(tmp_path_factory):
    """One valid recording per writable format: name → path."""
    folder = tmp_path_factory.mktemp("good")
    raw = make_recording(duration_s=20).raw
    paths = {"fif": folder / "rec_raw.fif"}
    raw.save(paths["fif"], verbose="error")
    for fmt in ("edf", "bdf", "vhdr", "set"):
        paths[fmt] = folder / f"rec.{fmt}"
        kw = {"physical_range": "channelwise"} if fmt in ("edf", "bdf") else {}
        mne.export.export_raw(paths[fmt], raw, verbose="error", **kw)
    return paths


FORMATS = ("fif", "edf", "bdf", "vhdr", "set")
FILE_NAME = {"fif": "x_raw.fif", "edf": "x.edf", "bdf": "x.bdf", "vhdr": "x.vhdr", "set": "x.set", "mat": "x.mat"}


def _header_only(good: Path) -> bytes:
    return good.read_bytes()[:100]


#: id → (content of a file named like FILE_NAME[fmt] given the good file, message fragment).
CORRUPT_CONTENT = {
    "empty": (lambda good: b"", "empty file (0 bytes)"),
    "random bytes": (lambda good: GARBAGE, ""),
    "first 100 bytes only": (_header_only, ""),
    "a PNG renamed": (lambda good: b"\x89PNG\r\n\x1a\n" + GARBAGE[:500], ""),
    "text": (lambda good: b"onset,duration\n1,2\n" * 10, ""),
}


@pytest.mark.parametrize("fmt", [*FORMATS, "mat"])
@pytest.mark.parametrize("content", list(CORRUPT_CONTENT))
def test_corrupt_recording_files(tmp_path, good_files, fmt, content):
    make, fragment = CORRUPT_CONTENT[content]
    path = tmp_path / FILE_NAME[fmt]
    path.write_bytes(make(good_files.get(fmt, good_files["fif"])))
    with pytest.raises(BciBrakeError) as err:
        bb.read_recording(path)
    assert_clear(err.value, str(path), fragment)


def test_brainvision_header_whose_data_file_is_missing(tmp_path, good_files):
    for p in good_files["vhdr"].parent.glob("rec.v*"):
        shutil.copy(p, tmp_path / p.name)
    with pytest.raises(DataFormatError) as err:
        bb.read_recording(tmp_path / "rec.vhdr")
    assert_clear(err.value, "rec.vhdr: cannot read as a BrainVision file", "No such file")


@pytest.mark.parametrize("fmt", ["edf", "bdf", "vhdr"])
def test_recording_truncated_mid_sample(tmp_path, good_files, fmt):
    for p in good_files[fmt].parent.glob("rec.*"):
        shutil.copy(p, tmp_path / p.name)
    data = tmp_path / ("rec.eeg" if fmt == "vhdr" else f"rec.{fmt}")
    data.write_bytes(data.read_bytes()[:-7])
    with pytest.raises(DataFormatError) as err:
        bb.read_recording(tmp_path / f"rec.{fmt}")
    assert_clear(err.value, "truncated")


@pytest.mark.parametrize(("n_samples", "gap"), [(3, False), (4, True)])
def test_a_recording_shorter_than_the_emg_smoothing_is_read(tmp_path, n_samples, gap):
    # the EMG envelope's 25 ms smoothing (5 samples at 200 Hz) was longer than the recording: an IndexError
    data = RNG.normal(0, 10e-6, (3, n_samples))
    data[1, 1] = np.nan if gap else data[1, 1]
    info = mne.create_info(["Cz", "EMG", "brake"], 200.0, ["eeg", "emg", "misc"])
    path = tmp_path / "short_raw.fif"
    mne.io.RawArray(data, info, verbose="error").save(path, verbose="error")
    rec = bb.read_recording(path)
    assert rec.raw.n_times == n_samples


def test_a_recording_too_slow_for_emg_onsets_is_refused_in_one_line(tmp_path):
    # at 44.44 Hz or less the EMG band (20 Hz up to 0.45 · sfreq) is empty: scipy's "Wn[0] must be less than Wn[1]"
    info = mne.create_info(["Cz", "Pz", "EMG"], 40.0, ["eeg", "eeg", "emg"])
    path = tmp_path / "slow_raw.fif"
    mne.io.RawArray(RNG.normal(0, 10e-6, (3, 400)), info, verbose="error").save(path, verbose="error")
    with pytest.raises(ValidationError) as err:
        bb.read_recording(path)
    assert_clear(err.value, "slow_raw.fif: sfreq: expected above 44.44 Hz for EMG onsets in the 20-90 Hz band, "
                 "got 40 Hz")


@pytest.mark.parametrize(("name", "fragment"), [
    ("notes.txt", "got '.txt'"),
    ("windows.npy", "got '.npy'"),
    ("frames.csv", "got '.csv'"),
    ("recording", "got 'none'"),
    ("rec.FIF.zip", "got '.zip'"),
])
def test_unknown_formats_list_the_supported_ones(tmp_path, name, fragment):
    (tmp_path / name).write_bytes(GARBAGE)
    with pytest.raises(DataFormatError) as err:
        bb.read_recording(tmp_path / name)
    assert_clear(err.value, "expected a recording with extension .fif, .fif.gz, .vhdr, .edf, .bdf, .set, .cnt, .mat",
                 fragment)


@pytest.mark.parametrize(("make", "fragment"), [
    (lambda d: d / "missing.edf", "recording not found"),
    (lambda d: d, "expected a recording file, got a directory"),
])
def test_missing_file_and_directory(tmp_path, make, fragment):
    with pytest.raises(DataFormatError) as err:
        bb.read_recording(make(tmp_path))
    assert_clear(err.value, fragment)


# -- datasets ---------------------------------------------------------------------------------------------------
EEG = "sub-01/eeg/sub-01_task-drive_"
FRAMES = "sub-01/beh/sub-01_task-drive_frames.tsv"


def _write(rel: str, data: bytes | str):
    def mutate(root: Path) -> None:
        p = root / rel
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return mutate


def _truncate(rel: str, keep: int):
    def mutate(root: Path) -> None:
        p = root / rel
        p.write_bytes(p.read_bytes()[:keep])
    return mutate


def _remove(rel: str):
    return lambda root: (root / rel).unlink()


def _first_event(column: str, value: str):
    def mutate(root: Path) -> None:
        p = root / (EEG + "events.tsv")
        table = pd.read_csv(p, sep="\t", dtype=str, keep_default_na=False)
        table.loc[0, column] = value
        table.to_csv(p, sep="\t", index=False)
    return mutate


#: id → (mutation of a copy of the simulated BIDS dataset, message fragment).
DATASET_CASES = {
    "dataset_description.json not JSON": (_write("dataset_description.json", "{name: bci"),
                                          "dataset_description.json: cannot read dataset description"),
    "dataset_description.json empty": (_write("dataset_description.json", ""), "cannot read dataset description"),
    "events.tsv random bytes": (_write(EEG + "events.tsv", GARBAGE), EEG + "eeg.vhdr"),
    "events.tsv without onset": (_write(EEG + "events.tsv", "trial_type\tduration\nlead_brake\t0\n"), "onset"),
    # mne-bids fails on them first: its line named the .vhdr
    "events.tsv text onsets": (_write(EEG + "events.tsv", "onset\tduration\ttrial_type\nsoon\t0\tlead_brake\n"),
                               "events.tsv: expected a number of seconds in every onset (BIDS requires it), got "
                               "'soon' in row 1"),
    "events.tsv text duration": (_first_event("duration", "long"),
                                 "events.tsv: expected a number of seconds or n/a in every duration, got 'long' in "
                                 "row 1"),
    "events.tsv infinite onset": (_first_event("onset", "inf"),
                                  "events.tsv: expected a number of seconds in every onset (BIDS requires it), got "
                                  "'inf' in row 1"),
    "events.tsv infinite duration": (_first_event("duration", "-inf"),
                                     "events.tsv: expected a number of seconds or n/a in every duration, got '-inf' in "
                                     "row 1"),
    "events.tsv truncated mid-row": (
        lambda root: _truncate(EEG + "events.tsv", (root / (EEG + "events.tsv")).read_text().rindex("\t"))(root),
        "events.tsv: expected 5 fields in every row, got 4 in the last row (truncated file?)"),
    "events.tsv a row cut short inside": (
        lambda root: _write(EEG + "events.tsv",
                            (root / (EEG + "events.tsv")).read_text().replace("\n", "\n1.5\t0\n", 1))(root),
        "events.tsv: expected 5 fields in every row, got 2 in row 1 (line 2)"),
    # mne-bids reads a decimal comma's duration without a word; numpy's ValueError came next
    "events.tsv decimal-comma duration": (_first_event("duration", "2,875"),
                                          "events.tsv: expected a number of seconds or n/a in every duration, got "
                                          "'2,875' in row 1"),
    # MNE's Annotations assert on it: the message was a bare AssertionError against the .vhdr; and it was quoted as
    # pandas read it ('-0.5')
    "events.tsv negative duration as written": (_first_event("duration", "-0.50"),
                                                "events.tsv: expected a non-negative number of seconds or n/a in every "
                                                "duration, got '-0.50' in row 1"),
    "events.tsv overflowing onset as written": (_first_event("onset", "1e999"),
                                                "events.tsv: expected a number of seconds in every onset (BIDS "
                                                "requires it), got '1e999' in row 1"),
    "EEG data truncated mid-sample": (_truncate(EEG + "eeg.eeg", 1001),
                                      "truncated data file sub-01_task-drive_eeg.eeg"),
    "EEG data file missing": (_remove(EEG + "eeg.eeg"), "No such file"),
    "EEG header empty": (_write(EEG + "eeg.vhdr", ""), "empty file (0 bytes)"),
    "EEG header random bytes": (_write(EEG + "eeg.vhdr", GARBAGE), "cannot read BIDS recording"),
    "channels.tsv cut at a row boundary": (
        lambda root: _write(EEG + "channels.tsv", "".join((root / (EEG + "channels.tsv")).read_text().splitlines(
            True)[:11]))(root),
        "channels.tsv: expected a row for every electrode of sub-01_task-drive_eeg.vhdr, got missing F2, F4"),
    "channels.tsv empty": (_write(EEG + "channels.tsv", ""), "channels.tsv: expected a row for every electrode"),
    # mne-bids' KeyError was reported against the .vhdr, naming neither the table nor its column
    "participants.tsv without participant_id": (_write("participants.tsv", "age\tsex\nn/a\tn/a\n"),
                                                "participants.tsv: expected a participant_id column (the row of each "
                                                "subject), got missing participant_id"),
    "participants.tsv empty": (_write("participants.tsv", ""), "participants.tsv: expected a participant_id column"),
    "scans.tsv without filename": (_write("sub-01/sub-01_scans.tsv", "acq_time\n2000-01-01T00:00:00.000000Z\n"),
                                   "sub-01_scans.tsv: expected a filename column (the row of each recording), got "
                                   "missing filename"),
    "scans.tsv empty": (_write("sub-01/sub-01_scans.tsv", ""), "sub-01_scans.tsv: expected a filename column"),
    "frame log not text": (_write(FRAMES, b"\xff\xfe\x00garbage"), "frames.tsv: cannot read frame log"),
    "frame log truncated mid-row": (lambda root: _truncate(FRAMES, (root / FRAMES).stat().st_size - 9)(root),
                                    "frames.tsv: expected 8 fields in every row, got 6 in the last row"),
    "frame log without t_sim": (lambda root: _write(FRAMES, (root / FRAMES).read_text().replace("t_sim", "time"))(root),
                                "got missing t_sim"),
}


@pytest.fixture(scope="module")
def one_subject_bids(sim_dataset, tmp_path_factory):
    """A copy of the simulated dataset reduced to sub-01 (the cases damage sub-01)."""
    root = tmp_path_factory.mktemp("one_subject") / "bids"
    shutil.copytree(sim_dataset, root, ignore=shutil.ignore_patterns("sub-02", "sub-03"))
    return root


@pytest.mark.parametrize("case", list(DATASET_CASES))
def test_damaged_bids_datasets(tmp_path, one_subject_bids, case):
    mutate, fragment = DATASET_CASES[case]
    root = tmp_path / "bids"
    shutil.copytree(one_subject_bids, root)
    mutate(root)
    for target in (root, root / (EEG + "eeg.vhdr")):  # the dataset, and its file on its own
        with pytest.raises(BciBrakeError) as err:
            bb.read_dataset(target)
        assert_clear(err.value, fragment)


def _bids_without_subjects(folder: Path) -> Path:
    (folder / "dataset_description.json").write_text("{}")
    return folder


def _a_file(folder: Path) -> Path:
    (folder / "file").write_text("x")
    return folder / "file"


@pytest.mark.parametrize(("make", "kwargs", "error", "fragment"), [
    (lambda d: d / "nowhere", {}, DataFormatError, "dataset not found"),
    (lambda d: d, {}, DataFormatError, "expected a BIDS root (dataset_description.json), a recording file or a folder"),
    (_bids_without_subjects, {}, DataFormatError, "expected at least one subject, got none"),
    (lambda d: d, {"subjects": "01,../02"}, ValidationError, "got unknown ../02"),
    (lambda d: d, {"exclude_subjects": "09"}, ValidationError, "exclude_subjects: expected some of 01, got unknown 09"),
    (lambda d: d, {"subjects": " , "}, ValidationError, "subjects: expected a comma-separated list"),
    (lambda d: d, {"subjects": "01", "exclude_subjects": "01"}, ValidationError, "expected at least one subject left"),
])
def test_dataset_roots_and_subject_filters(tmp_path, one_subject_bids, make, kwargs, error, fragment):
    data = make(tmp_path) if not kwargs else one_subject_bids
    (tmp_path / "notes.txt").write_text("not a dataset")
    with pytest.raises(error) as err:
        bb.read_dataset(data, **kwargs)
    assert_clear(err.value, fragment)


# -- frame logs -------------------------------------------------------------------------------------------------
def _frames_text(n=40, sep="\t") -> str:
    rows = [sep.join(FRAME_COLUMNS)]
    rows += [sep.join(map(str, (i, i / 20, 0, 1, 0, 27.5, 0, 0))) for i in range(n)]
    return "\n".join(rows) + "\n"


FRAME_CASES = {
    "empty": ("frames.tsv", b"", DataFormatError, "expected a frame log, got an empty file"),
    "random bytes": ("frames.tsv", GARBAGE, DataFormatError, "cannot read frame log"),
    "UTF-16": ("frames.tsv", _frames_text().encode("utf-16"), DataFormatError, "cannot read frame log"),
    "header only": ("frames.tsv", _frames_text(0).encode(), ValidationError, "expected at least one frame, got 0 rows"),
    "cut inside the last row": ("frames.tsv", _frames_text().encode()[:-12], DataFormatError,
                                "in the last row (truncated file?)"),
    "a row cut short inside": ("frames.tsv", _frames_text().replace("\n3\t", "\n3\t0.15\n", 1).encode(),
                               DataFormatError, "expected 8 fields in every row, got 2 in line 5"),
    "a quote never closed on its line": (
        "frames.tsv", "\n".join(f"{r}\t{n}" for r, n in zip(_frames_text().splitlines(), [
            "note", *["ok"] * 3, '"unclosed remark', *["ok"] * 5, 'ends here"', *["ok"] * 30])).encode(),
        DataFormatError, "expected one frame per line, got a quote opened on line 5 and closed only on line 11"),
    # refused as missing every column without naming the separator
    "commas in a .tsv": ("frames.tsv", _frames_text(sep=",").encode(), ValidationError,
                         "frames.tsv: expected columns separated by '\\t' (a .tsv file), got a header separated by "
                         "','; write it with '\\t', or name the file .csv"),
    # a spreadsheet's CSV in a decimal-comma locale: before, rows of more fields than the header, or no columns
    "semicolons in a .csv": ("frames.csv", _frames_text(sep=";").replace(".", ",").encode(), ValidationError,
                             "frames.csv: expected columns separated by ',' (a .csv file), got a header separated "
                             "by ';'; write it with ','"),
    "quoted names separated by semicolons": (
        "frames.csv", _frames_text(sep=";").replace("frame;t_sim", '"frame";"t_sim"').encode(), ValidationError,
        "got a header separated by ';'"),
    # refused as missing columns without saying why
    "', ' separators in a .csv": ("frames.csv", _frames_text(sep=", ").encode(), ValidationError,
                                  "frames.csv: expected header names separated by ',' alone, got spaces around its "
                                  "names (' t_sim' for t_sim)"),
    "random parquet": ("frames.parquet", GARBAGE, DataFormatError, "cannot read frame log"),
    "text frame numbers": ("frames.csv", _frames_text(sep=",").replace("\n3,", "\nthree,").encode(), ValidationError,
                           "expected numeric frame, got 'three'"),
    "Inf t_sim": ("frames.csv", _frames_text(sep=",").replace(",0.25,", ",inf,").encode(), ValidationError,
                  "t_sim: expected finite seconds, got inf at row 5 (1 rows like it)"),
    "n/a frame number": ("frames.tsv", _frames_text().replace("\n3\t", "\nn/a\t").encode(), ValidationError,
                         "frame: expected integer frame numbers, got nan at row 3 (1 rows like it)"),
    "unknown extension": ("frames.json", b"{}", DataFormatError, "expected a frame log with extension .tsv, .csv"),
}


@pytest.mark.parametrize("case", list(FRAME_CASES))
def test_bad_frame_logs(tmp_path, case):
    name, content, error, fragment = FRAME_CASES[case]
    (tmp_path / name).write_bytes(content)
    with pytest.raises(error) as err:
        read_frames(tmp_path / name)
    assert_clear(err.value, fragment)


def test_a_frame_log_that_is_a_folder_is_named_a_folder(tmp_path):
    (tmp_path / "frames.parquet").mkdir()  # a Parquet dataset of part files
    with pytest.raises(DataFormatError) as err:
        read_frames(tmp_path / "frames.parquet")
    assert_clear(err.value, "frames.parquet: expected a frame log file, got a folder")


def test_a_frame_log_without_final_newline_is_read(tmp_path):
    (tmp_path / "frames.tsv").write_text(_frames_text().rstrip("\n"))
    assert len(read_frames(tmp_path / "frames.tsv")) == 40


@pytest.mark.parametrize("sep", ["\t", ","])
def test_empty_spreadsheet_rows_are_read_as_blank_lines(tmp_path, sep):
    # a spreadsheet saves rows it once held as delimiters only: no frame there, like a blank line
    text = _frames_text(sep=sep).splitlines()
    empty = sep * (len(FRAME_COLUMNS) - 1)
    path = tmp_path / ("frames.tsv" if sep == "\t" else "frames.csv")
    path.write_text("\n".join([*text[:11], empty, *text[11:], empty, empty]) + "\n")
    frames = read_frames(path)  # refused as "non-integer frame numbers" before
    assert frames["frame"].tolist() == list(range(40)) and frames["t_sim"].iloc[10] == 0.5

def test_a_delimiter_ending_every_row_is_read(tmp_path):
    text = _frames_text().splitlines()
    (tmp_path / "frames.tsv").write_text("\n".join([text[0], *(row + "\t" for row in text[1:])]) + "\n")
    frames = read_frames(tmp_path / "frames.tsv")  # not the first column taken as the index, the rest shifted
    assert frames["frame"].tolist() == list(range(40)) and frames["t_sim"].iloc[3] == 0.15


def test_row_names_and_quoted_multi_line_notes_are_read(tmp_path):
    text = _frames_text().splitlines()  # R's write.table: a row name first, not named in the header
    (tmp_path / "frames.tsv").write_text("\n".join([text[0], *(f'"{i + 1}"\t{row}' for i, row in
                                                                enumerate(text[1:]))]) + "\n")
    frames = read_frames(tmp_path / "frames.tsv")
    assert frames["frame"].tolist() == list(range(40)) and frames["t_sim"].iloc[3] == 0.15
    notes = pd.read_csv(io.StringIO(_frames_text(sep=","))).assign(note="ok")
    notes.loc[5, "note"] = "operator:\nsubject sneezed, twice"  # one quoted field over two lines
    notes.to_csv(tmp_path / "frames.csv", index=False)
    assert read_frames(tmp_path / "frames.csv")["note"].iloc[5] == "operator:\nsubject sneezed, twice"


def test_long_text_fields_and_blank_lines_are_read(tmp_path):
    rows = _frames_text(sep=",").splitlines()
    long_note = '"' + "x" * 200_000 + '"'  # beyond the csv module's default field limit; pandas reads it
    text = "\n".join([rows[0] + ",note", rows[1] + "," + long_note, "   ", *[r + ",ok" for r in rows[2:]]]) + "\n"
    (tmp_path / "frames.csv").write_text(text)
    frames = read_frames(tmp_path / "frames.csv")
    assert len(frames) == 40 and len(frames["note"].iloc[0]) == 200_000


def test_truncated_parquet_frame_log(tmp_path):
    import pandas as pd

    pd.read_csv(__import__("io").StringIO(_frames_text()), sep="\t").to_parquet(tmp_path / "ok.parquet")
    data = (tmp_path / "ok.parquet").read_bytes()
    (tmp_path / "frames.parquet").write_bytes(data[: len(data) // 2])
    with pytest.raises(DataFormatError) as err:
        read_frames(tmp_path / "frames.parquet")
    assert_clear(err.value, "frames.parquet: cannot read frame log")


def _parquet_without_its_middle(path: Path) -> None:
    """Its first half and its footer: pyarrow raises OSError (thrift), not ArrowInvalid."""
    pd.DataFrame({"frame": [0]}).to_parquet(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] + data[-8:])


@pytest.mark.parametrize("make, fragment", [
    (lambda p: pd.DataFrame({"frame": [0]}).to_parquet(p), "expected a live session's scores file (a session "
     "summary in its Parquet metadata), got a Parquet file without one"),  # a labels file, say: was a KeyError
    (lambda p: p.write_text("frame\tt_sim\n0\t0.0\n"), "expected a live session's scores file, got an unreadable "
     "file"),  # a TSV: ArrowInvalid
    (_parquet_without_its_middle, "expected a live session's scores file, got an unreadable file"),
])
def test_a_file_without_a_live_session_summary(tmp_path, make, fragment):
    from bci_brake.live import read_summary

    make(tmp_path / "scores.parquet")
    with pytest.raises(DataFormatError) as err:
        read_summary(tmp_path / "scores.parquet")
    assert_clear(err.value, f"scores.parquet: {fragment}")


def _parquet_dataset_folder(path: Path) -> None:
    """A folder of part files, as Spark or dask write ``labels.parquet``."""
    path.mkdir()
    pd.DataFrame({"frame": [0], "quality": ["ok"]}).to_parquet(path / "part-00000.parquet")


@pytest.mark.parametrize("make, fragment", [
    (lambda p: None, "labels file not found"),
    (_parquet_dataset_folder, "expected a labels file, got a folder (a dataset of part files? read it with "
     "pandas.read_parquet and pass the table)"),  # was "labels file not found"
])
def test_a_labels_path_that_is_no_labels_file(tmp_path, make, fragment):
    from bci_brake.labeling import read_labels
    from bci_brake.trainer_dataset import FrameLabelDataset

    make(tmp_path / "labels.parquet")
    for read in (read_labels, FrameLabelDataset):
        with pytest.raises(DataFormatError) as err:
            read(tmp_path / "labels.parquet")
        assert_clear(err.value, f"labels.parquet: {fragment}")


# -- model bundles ----------------------------------------------------------------------------------------------
def _card_edit(edit):
    def mutate(bundle: Path) -> None:
        card = json.loads((bundle / "card.json").read_text())
        edit(card)
        (bundle / "card.json").write_text(json.dumps(card))
    return mutate


def _rehash(bundle: Path) -> None:
    """Make the card's hash match the (modified) weights, as a forger who rewrites both would."""
    import hashlib

    card = json.loads((bundle / "card.json").read_text())
    card["files"] = {"model.skops": hashlib.sha256((bundle / "model.skops").read_bytes()).hexdigest()}
    (bundle / "card.json").write_text(json.dumps(card))


def _truncated_weights_rehashed(bundle: Path) -> None:
    w = bundle / "model.skops"
    w.write_bytes(w.read_bytes()[:200])
    _rehash(bundle)


def _random_weights_rehashed(bundle: Path) -> None:
    (bundle / "model.skops").write_bytes(GARBAGE)
    _rehash(bundle)


def _weight_members_truncated_rehashed(bundle: Path) -> None:
    """A zip whose schema reads but whose arrays are cut short (a repacked archive)."""
    import zipfile

    w = bundle / "model.skops"
    with zipfile.ZipFile(io.BytesIO(w.read_bytes())) as old:
        members = {n: old.read(n) for n in old.namelist()}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as new:
        for n, data in members.items():
            new.writestr(n, data[: len(data) // 2] if n.endswith(".npy") else data)
    w.write_bytes(buf.getvalue())
    _rehash(bundle)


#: id → (mutation of a copy of a good bundle directory, error class, message fragment).
BUNDLE_CASES = {
    "card.json missing": (_remove("card.json"), ModelError, "expected a model card, got none"),
    "card.json empty": (_write("card.json", ""), ModelError, "card.json: expected valid JSON"),
    "card.json not JSON": (_write("card.json", "{'name': 'riemann'}"), ModelError, "card.json: expected valid JSON"),
    "card.json binary": (_write("card.json", GARBAGE), ModelError, "card.json: expected valid JSON"),
    "card.json a list": (_write("card.json", "[1, 2]"), ModelError, "expected a JSON object, got list"),
    # a RecursionError and a ValueError (int()'s 4300 digits) escaped instead
    "card.json nested 100,000 deep": (_write("card.json", "[" * 100_000 + "]" * 100_000), ModelError,
                                      "card.json: expected valid JSON, got arrays or objects nested too deeply"),
    "card.json with a 4,301-digit integer": (_write("card.json", '{"format": ' + "9" * 4301 + "}"), ModelError,
                                             "card.json: expected numbers of at most 4300 digits"),
    "card without ch_names": (_card_edit(lambda c: c.pop("ch_names")), ModelError,
                              "got a card without ch_names (corrupt card)"),
    "card with no weight hashes": (_card_edit(lambda c: c.update(files={})), ModelError,
                                   "files: expected weight file hashes"),
    "card naming a weight file outside": (_card_edit(lambda c: c.update(files={"../../secret.skops": "0" * 64})),
                                          ModelError,
                                          "files: expected model.skops or model.pt, got '../../secret.skops'"),
    "weights missing": (_remove("model.skops"), ModelError, "expected the weight file listed in the card"),
    "weights tampered (one byte)": (lambda b: flip_byte(b / "model.skops"), ModelError,
                                    "model.skops: sha256 mismatch"),
    "weights truncated": (_truncate("model.skops", 200), ModelError, "sha256 mismatch"),
    "weights truncated, hash forged": (_truncated_weights_rehashed, ModelError,
                                       "model.skops: expected a skops archive"),
    "weights random, hash forged": (_random_weights_rehashed, ModelError, "model.skops: expected a skops archive"),
    "weights' arrays truncated, hash forged": (_weight_members_truncated_rehashed, ModelError,
                                               "model.skops: expected a skops archive, got an unreadable file"),
    "window step past float range": (_card_edit(lambda c: c["window_spec"].update(step_s=10**400)), ModelError,
                                     "expected a complete, valid card, got ValidationError: step_s: expected a "
                                     "positive finite number"),
    "unknown window-spec key": (_card_edit(lambda c: c["window_spec"].update(window_ms=600)), ModelError,
                                "expected a complete, valid card"),
    "preprocessing parameters broken": (_card_edit(lambda c: c["preprocessing"]["params"].update(l_freq=-1)),
                                        ModelError, "card.json: preprocessing.params: l_freq: expected 0 < l_freq"),
    # every score refused the caller's windows of the card's own length instead
    "no context before the window for the baseline": (
        _card_edit(lambda c: (c["window_spec"].update(context_s=0.0),
                              c.update(context_s=0.0, n_times=round(c["window_s"] * c["sfreq"])))),
        ModelError, "card.json: n_times: expected at least "),
}


@pytest.mark.parametrize("case", list(BUNDLE_CASES))
def test_damaged_bundles_are_refused(registry_copy, case):
    mutate, error, fragment = BUNDLE_CASES[case]
    bundle = registry_copy / "riemann" / "1"
    mutate(bundle)
    with pytest.raises(error) as err:
        load_model(bundle)
    assert_clear(err.value, fragment)


@pytest.mark.parametrize(("make", "fragment"), [
    (lambda d: d / "nothing", "expected a model bundle directory, got nothing"),
    (_a_file, "expected a model bundle directory, got a file"),
    (lambda d: d, "expected a model card, got none"),
])
def test_not_a_bundle(tmp_path, make, fragment):
    with pytest.raises(ModelError) as err:
        load_model(make(tmp_path))
    assert_clear(err.value, fragment)


# -- registries and model names ---------------------------------------------------------------------------------
BAD_NAMES = ["../riemann", "riemann/1", "riemann\\1", "..", ".", "", ".hidden", "/etc/passwd", "a" * 65,
             "riemann\x00", "riemann name", "riemann@", "riemann@0", "riemann@-1", "riemann@1.5", "riemann@latest"]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_model_names_with_path_parts_are_refused(registry_copy, name):
    with pytest.raises(ValidationError) as err:
        resolve(registry_copy, name)
    assert_clear(err.value, "expected")
    assert "model" in str(err.value)


# "" saved under the bundle's own name instead (as if no name had been given)
@pytest.mark.parametrize("name", ["", " ", "../riemann", "riemann@2"])
def test_bad_names_are_refused_when_saving_to_a_registry(rel_bundle, tmp_path, name):
    with pytest.raises(ValidationError) as err:
        save_to_registry(rel_bundle, tmp_path / "registry", name)
    assert_clear(err.value, "model name: expected letters, digits", f"got {name!r}")
    assert not (tmp_path / "registry").exists()


@pytest.mark.parametrize(("make", "fragments"), [
    (lambda d: d / "missing", ("registry: expected a directory of <name>/<version>/ bundles, got no such folder",)),
    (lambda d: d, ("'riemann'", "got an unknown name")),
])
def test_missing_or_empty_registry(tmp_path, make, fragments):
    with pytest.raises(ModelError) as err:
        resolve(make(tmp_path), "riemann")
    assert_clear(err.value, *fragments)


def test_unknown_version_lists_the_existing_ones(registry_copy):
    with pytest.raises(ModelError) as err:
        resolve(registry_copy, "riemann@7")
    assert_clear(err.value, "expected one of versions 1, got 7")

