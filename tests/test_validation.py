"""Uniform input checks and atomic writes."""

import pickle

import numpy as np
import pytest

from bci_brake.atomic import OutputError, atomic_dir, atomic_path, atomic_write_text
from bci_brake.validation import (
    ChannelError,
    SampleRangeError,
    StreamVoltsCheck,
    ValidationError,
    check_flag,
    check_names,
    check_recording,
    check_sfreq,
    check_unique,
    check_window_stack,
    check_windows,
    describe_missing,
    parse_list,
)


def test_check_windows_promotes_and_validates():
    x = np.random.default_rng(0).normal(size=(4, 10)) * 1e-5
    out = check_windows(x, 4, 10)
    assert out.shape == (1, 4, 10)
    with pytest.raises(ValidationError, match=r"expected 4 channels, got 3"):
        check_windows(x[:3], 4, 10)
    with pytest.raises(ValidationError, match=r"expected 12 samples per window, got 10"):
        check_windows(x, 4, 12)
    bad = x.copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValidationError, match=r"finite.*channel 2, sample 3"):
        check_windows(bad, 4, 10)
    with pytest.raises(ValidationError, match="microvolts passed as volts"):
        check_windows(x * 1e6, 4, 10)
    with pytest.raises(ValidationError, match="volts passed as microvolts"):
        check_windows(x * 1e-6, 4, 10)
    huge = x.copy()
    huge[1, 7] = -2.0  # finite, but no amplifier's: a window's covariance would overflow further on
    with pytest.raises(SampleRangeError, match=r"within ±1 V .*got -2 V at window 0, channel 1, sample 7") as info:
        check_windows(huge, 4, 10, check_units=False)
    assert info.value.index == (0, 1, 7) and info.value.value == -2.0
    # renamed by a caller that reordered the rows, and rebuilt whole in another process (joblib workers)
    moved = pickle.loads(pickle.dumps(info.value.at("channel 'Cz' (row 3 as sent), sample 7", name="chunk")))
    assert type(moved) is SampleRangeError and moved.index == (0, 1, 7)
    assert str(moved) == ("chunk: expected samples within ±1 V (beyond any EEG amplifier's range), got -2 V at "
                          "channel 'Cz' (row 3 as sent), sample 7")
    # a caller that prefixes the message rebuilds the error from it alone (evaluate names the pipeline or fold)
    prefixed = type(info.value)(f"lda-haufe, fold sub-01: {info.value}")
    assert isinstance(prefixed, ValidationError) and prefixed.index == () and str(prefixed).startswith("lda-haufe")
    with pytest.raises(ValidationError, match="microvolts passed as volts"):  # a unit mix-up is named as one
        check_recording(np.tile(x, 5) * 1e6, 4, 10)
    with pytest.raises(ValidationError, match=r"within ±1 V"):
        check_recording(np.hstack([huge, np.tile(x, 4)]), 4, 10)
    with pytest.raises(ValidationError, match=r"expected real numbers \(integers or floats\), got <U1"):
        check_windows(np.array([["a"] * 10] * 4), 4, 10)
    with pytest.raises(ValidationError, match="shape"):
        check_windows(np.zeros(10), 4, 10)


def test_float16_windows_come_back_float32_as_documented():
    x = (np.random.default_rng(0).normal(size=(2, 4, 10)) * 1e-4).astype(np.float16)
    for out in (check_windows(x, 4, 10), check_recording(x[0], 4, 10)[np.newaxis]):
        assert out.dtype == np.float32  # was float16, which neither docstring names
        np.testing.assert_array_equal(out, x[: len(out)].astype(np.float32))


def test_longdouble_windows_come_back_float64_as_documented():
    x = np.random.default_rng(0).normal(size=(2, 4, 10)) * 1e-4
    for out in (check_windows(x.astype(np.longdouble), 4, 10),
                check_recording(x[0].astype(np.longdouble), 4, 10)[np.newaxis]):
        assert out.dtype == np.float64  # was float128, which neither docstring names
        np.testing.assert_array_equal(out, x[: len(out)])


def test_check_window_stack_names_shape_and_length():
    x = np.zeros((2, 3, 10), dtype=np.float32)
    assert check_window_stack(x).dtype == np.float64
    assert check_window_stack(x, dtype=None).dtype == np.float32
    with pytest.raises(ValidationError, match=r"X: expected 3 dimensions \(n_windows, n_channels, n_times\), "
                                              r"got shape \(3, 10\)"):
        check_window_stack(x[0], name="X")
    with pytest.raises(ValidationError, match="windows: expected at least 11 samples, got 10"):
        check_window_stack(x, min_samples=11)


def test_channel_messages():
    assert describe_missing(["Fz", "Cz", "Pz"], ["Fz"]) == "missing Cz, Pz"
    with pytest.raises(ChannelError, match="duplicates Cz"):
        check_unique(["Cz", "Pz", "Cz"])


def test_sfreq_and_lists():
    assert check_sfreq(200, 200.0) == 200.0
    with pytest.raises(ValidationError, match="expected 200 Hz, got 250 Hz"):
        check_sfreq(250, 200.0)
    assert parse_list("01, 02,", "subjects") == ["01", "02"]
    assert parse_list(None, "subjects") is None
    with pytest.raises(ValidationError, match="subjects"):
        parse_list(" , ", "subjects")


def test_flags_are_true_or_false_only():
    assert check_flag(np.bool_(True), "soft") is True
    for value in ("no", 0, None):  # bool("no") is True; 0 and None are easily meant as "off" but are no flags
        with pytest.raises(ValidationError, match=r"soft: expected True or False, got "):
            check_flag(value, "soft")


def test_channel_names_are_a_collection_of_strings():
    assert check_names(("Cz", "Pz")) == ["Cz", "Pz"] and check_names(np.array(["Cz"])) == ["Cz"]
    # list("Cz") is ["C", "z"]; a dict's keys hold no rows; a set's order is its hashes', not the rows'
    for value in ("Cz", None, {"Cz": 0}, ["Cz", 3], {"Cz", "Pz"}, frozenset(["Cz"])):
        with pytest.raises(ValidationError, match=r"ch_names: expected a list of channel names, got "):
            check_names(value)


def test_atomic_file_write_leaves_nothing_on_failure(tmp_path):
    dest = tmp_path / "out.txt"
    atomic_write_text(dest, "first")
    with pytest.raises(RuntimeError):
        with atomic_path(dest) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("interrupted")
    assert dest.read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_dir_replaces_whole_directory(tmp_path):
    dest = tmp_path / "bundle"
    with atomic_dir(dest) as tmp:
        (tmp / "a").write_text("1")
    with atomic_dir(dest) as tmp:
        (tmp / "b").write_text("2")
    assert sorted(p.name for p in dest.iterdir()) == ["b"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]


@pytest.mark.parametrize("exchange", [True, False])
def test_replacing_a_directory_never_loses_the_old_one(tmp_path, monkeypatch, exchange):
    import os

    import bci_brake.atomic as atomic

    if not exchange:  # a file system without RENAME_EXCHANGE: the old directory is moved aside, then back
        monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    elif not atomic._exchange(tmp_path, tmp_path):
        pytest.skip("no renameat2(RENAME_EXCHANGE) here")
    dest = tmp_path / "bundle"
    with atomic_dir(dest) as tmp:
        (tmp / "card.json").write_text("old")
    with atomic_dir(dest) as tmp:
        (tmp / "card.json").write_text("new")
    assert (dest / "card.json").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]
    if not exchange:
        real, calls = os.replace, []

        def failing_second(src, dst):
            calls.append(dst)
            if len(calls) == 2:
                raise OSError(39, "Directory not empty")
            return real(src, dst)

        monkeypatch.setattr(atomic.os, "replace", failing_second)
        with pytest.raises(OutputError, match="could not write"):
            with atomic_dir(dest) as tmp:
                (tmp / "card.json").write_text("newer")
        monkeypatch.setattr(atomic.os, "replace", real)
        assert (dest / "card.json").read_text() == "new"  # put back
        assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]


def test_an_interrupt_between_the_fallback_renames_puts_the_old_directory_back(tmp_path, monkeypatch):
    import os

    import bci_brake.atomic as atomic

    dest = tmp_path / "bundle"
    with atomic_dir(dest) as tmp:
        (tmp / "card.json").write_text("old")
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)  # the old directory is moved aside first
    real, calls = os.replace, []

    def interrupted_second(src, dst):
        calls.append(dst)
        if len(calls) == 2:  # Ctrl-C after the old directory went aside, before the new one came in
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", interrupted_second)
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(dest) as tmp:
            (tmp / "card.json").write_text("new")
    monkeypatch.setattr(atomic.os, "replace", real)
    assert (dest / "card.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]


def test_a_set_aside_directory_of_a_killed_writer_is_removed(tmp_path):
    from bci_brake.atomic import _host

    dest = tmp_path / "bundle"
    stale = tmp_path / f".bundle.old-{_host()}-999999999"  # no such process
    stale.mkdir()
    (stale / "card.json").write_text("old")
    with atomic_dir(dest) as tmp:
        (tmp / "card.json").write_text("new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]


def test_atomic_outputs_get_the_permissions_of_the_umask(tmp_path):
    from bci_brake.atomic import _UMASK

    plain = tmp_path / "plain"
    plain.write_text("x")
    (tmp_path / "plain-dir").mkdir()
    atomic_write_text(tmp_path / "f.txt", "data")
    with atomic_dir(tmp_path / "d") as tmp:
        (tmp / "a").write_text("1")
    assert (tmp_path / "f.txt").stat().st_mode & 0o777 == 0o666 & ~_UMASK == plain.stat().st_mode & 0o777
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o777 & ~_UMASK == (tmp_path / "plain-dir").stat().st_mode & 0o777


def test_unwritable_destination_is_a_clear_error(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where a directory should be")
    with pytest.raises(OutputError, match="expected a writable directory"):
        atomic_write_text(blocker / "x.txt", "data")
    with pytest.raises(OutputError, match="expected a writable directory"):
        with atomic_dir(blocker / "bundle"):
            pass


def test_missing_parent_is_created(tmp_path):
    atomic_write_text(tmp_path / "a" / "b" / "c.txt", "ok")
    assert (tmp_path / "a" / "b" / "c.txt").read_text() == "ok"


def test_an_electrode_pop_leaves_the_units_check_to_the_typical_window():
    rng = np.random.default_rng(0)
    X = rng.normal(0, 10e-6, (100, 4, 50))
    X[37, 2, 25:] += 20e-3  # a 20 mV step in one window (a DC-coupled electrode losing contact)
    assert check_windows(X, 4, 50).shape == X.shape
    assert check_windows(X[36:38], 4, 50).shape == (2, 4, 50)  # one good window of two is typical enough
    data = np.concatenate(list(X), axis=1)
    assert check_recording(data, 4, 50).shape == data.shape
    with pytest.raises(ValidationError, match=r"a typical window's peak-to-peak <= 0.01 V per channel\), got "
                                              r"[\d.]+; were microvolts passed as volts"):
        check_windows(X * 1e6, 4, 50)  # a unit mix-up scales every window
    with pytest.raises(ValidationError, match="were microvolts passed as volts"):
        check_windows(X[37], 4, 50)  # a window alone decides alone
    flat = X[:3].copy()
    flat[1:] = 0.0  # a dropout beside real EEG is no unit mix-up
    assert check_windows(flat, 4, 50).shape == (3, 4, 50)
    with pytest.raises(ValidationError, match="were volts passed as microvolts"):
        check_windows(X[:36] * 1e-6, 4, 50)


def test_a_stream_judges_units_on_its_recent_windows():
    rng = np.random.default_rng(1)
    check = StreamVoltsCheck("chunk", n_recent=8, n_judge=4)
    for _ in range(5):
        check.check(rng.normal(0, 10e-6, (4, 50)))
    pop = rng.normal(0, 10e-6, (4, 50))
    pop[1, 20:] += 50e-3
    for _ in range(4):  # fewer than half of the recent windows
        check.check(pop)
    with pytest.raises(ValidationError, match="chunk: expected volts"):
        for _ in range(8):  # a lasting change is refused once it is typical
            check.check(pop)
    with pytest.raises(ValidationError, match="chunk: expected volts"):
        StreamVoltsCheck("chunk").check(rng.normal(0, 10, (4, 50)))  # µV as volts: refused at the first window
    first = StreamVoltsCheck("chunk")
    first.check(pop)  # a pop in the very first window is no 10^3 mix-up yet
    with pytest.raises(ValidationError, match="chunk: expected volts"):
        for _ in range(first.n_judge):  # but a second of such windows is
            first.check(pop)


def test_flat_windows_say_nothing_about_a_streams_units():
    rng = np.random.default_rng(2)
    check = StreamVoltsCheck("chunk", n_recent=8)
    check.check(rng.normal(0, 10e-6, (4, 50)))
    for _ in range(3 * 8):  # a dropout longer than the memory: only the EEG before it is remembered
        check.check(np.zeros((4, 50)))
    check.check(rng.normal(0, 10e-6, (4, 50)))
    late = StreamVoltsCheck("chunk")
    for _ in range(late.n_judge - 1):  # an amplifier switched on late
        late.check(np.zeros((4, 50)))
    late.check(rng.normal(0, 10e-6, (4, 50)))
    pop = rng.normal(0, 10e-6, (4, 50))
    pop[1, 20:] += 30e-3
    popped = StreamVoltsCheck("chunk")
    popped.check(pop)  # a pop in the first window, then a dropout: the flat windows do not make it typical
    for _ in range(2 * popped.n_judge):
        popped.check(np.zeros((4, 50)))
    flat = StreamVoltsCheck("chunk")
    with pytest.raises(ValidationError, match="or are all channels flat"):
        for _ in range(flat.n_judge):  # nothing but flat windows
            flat.check(np.zeros((4, 50)))
    with pytest.raises(ValidationError, match="were volts passed as microvolts"):
        StreamVoltsCheck("chunk").check(rng.normal(0, 10e-12, (4, 50)))


def test_ascii_integers_are_the_whole_numbers_int_reads():
    from bci_brake.validation import is_ascii_integer

    assert is_ascii_integer("0") and is_ascii_integer("64") and is_ascii_integer("01")
    # "²" is a digit to str.isdigit and int()'s ValueError; "٣" int() reads; 5000 digits pass int()'s digit limit
    for text in ("²", "٣", "", "-1", "1.0", " 1", "9" * 5000):
        assert not is_ascii_integer(text)
