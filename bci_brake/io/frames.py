"""Simulator frame logs: one row per simulator frame, on the simulator's own clock.

The log is written by the driving simulator (and by :func:`bci_brake.simulate`) as BIDS-style TSV
(``sub-XX_task-drive_frames.tsv`` under ``beh/``); CSV and Parquet copies are read too. Columns are
:data:`~bci_brake.recording.FRAME_COLUMNS`; extra columns are kept.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..recording import FRAME_COLUMNS
from ..validation import (
    DataFormatError,
    ValidationError,
    check_path,
    check_rows,
    describe_exception,
    describe_missing,
    shown,
)

#: Frame-log extensions and the pandas reader used for each.
FRAME_EXTENSIONS = (".tsv", ".csv", ".parquet")
#: Pedal columns that must lie in [0, 1] (0 = released, 1 = fully pressed).
_PEDAL_COLUMNS = ("brake", "throttle")


def read_frames(path) -> pd.DataFrame:
    """Read and validate a simulator frame log.

    Parameters
    ----------
    path : str or Path
        A ``.tsv`` (BIDS; ``n/a`` is read as missing), ``.csv`` or ``.parquet`` file.

    Returns
    -------
    frames : DataFrame, shape (n_frames, n_columns)
        See :func:`validate_frames`.

    Raises
    ------
    DataFormatError
        Missing, empty, unreadable file, a folder, or unknown extension.
    ValidationError
        Readable file whose content breaks the frame-log schema, a text header with spaces beside its
        separators (``frame, t_sim``), or one separated by another character than the extension's (``;`` in a
        ``.csv``).
    """
    path = check_path(path)  # None or a number: a raw TypeError from Path
    ext = path.suffix.lower()
    if ext not in FRAME_EXTENSIONS:
        raise DataFormatError(
            f"{path}: expected a frame log with extension {', '.join(FRAME_EXTENSIONS)}, got {ext or 'none'!r}"
        )
    if path.is_dir():  # e.g. a Parquet dataset of part files, as Spark or dask write one
        raise DataFormatError(f"{path}: expected a frame log file, got a folder")
    if not path.is_file():
        raise DataFormatError(f"{path}: frame log not found")
    if path.stat().st_size == 0:
        raise DataFormatError(f"{path}: expected a frame log, got an empty file")
    sep = "\t" if ext == ".tsv" else ","
    if ext != ".parquet":
        _check_separator(path, sep)
    try:
        if ext == ".parquet":
            df = pd.read_parquet(path)
        else:
            df = pd.read_csv(path, sep=sep, na_values=["n/a"])
    except Exception as exc:  # pandas/pyarrow raise many types for corrupt files
        raise DataFormatError(f"{path}: cannot read frame log ({describe_exception(exc)})") from None
    # rows one field wider than the header: pandas takes their first field as the index, right for row names
    # (R's write.table) but not for a delimiter ending every row, which it would read shifted by one column
    if ext != ".parquet" and _check_rows(path, sep):
        df = pd.read_csv(path, sep=sep, na_values=["n/a"], index_col=False)
    if ext != ".parquet":  # rows of delimiters only (a spreadsheet's empty rows) hold no frame, as blank lines
        df = df.dropna(how="all").reset_index(drop=True)
        _check_header(df, path, sep)
    return validate_frames(df, what=str(path))


def _check_separator(path: Path, sep: str) -> None:
    """Refuse a text log whose header is separated by another character than its extension's (``;``, as spreadsheets
    write CSV in locales with a decimal comma), which was refused as missing every column, or as rows of more
    fields than the header, without naming the separator."""
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            header = f.readline(1 << 20)  # a header, not a whole file without line breaks
    except OSError:  # unreadable: the read below says so
        return

    def names(by: str) -> list[str]:  # quoted as spreadsheets may write them
        return [n.strip().strip('"') for n in header.split(by)]

    if FRAME_COLUMNS[0] in names(sep):
        return
    used = next((o for o in ("\t", ",", ";", "|") if FRAME_COLUMNS[0] in names(o)), None)
    if used is not None:
        rename = {"\t": ", or name the file .tsv", ",": ", or name the file .csv"}.get(used, "")  # ';', '|': none
        raise ValidationError(f"{path}: expected columns separated by {shown(sep)} (a {path.suffix.lower()} file), "
                              f"got a header separated by {shown(used)}; write it with {shown(sep)}{rename}")


def _check_header(df: pd.DataFrame, path: Path, sep: str) -> None:
    """Refuse a text log whose schema columns are named with spaces around them (``frame, t_sim``, or at either end
    of the header line), which would be refused as missing without saying why. Names are not stripped: the values
    of extra columns may start or end with spaces that belong to them."""
    padded = [c for c in df.columns if isinstance(c, str) and c.strip() in FRAME_COLUMNS
              and c.strip() not in df.columns]
    if padded:  # a space at either end of the line is beside no separator: "around its names" holds for all
        raise ValidationError(f"{path}: expected header names separated by {shown(sep)} alone, got spaces around "
                              f"its names ({shown(padded[0])} for {padded[0].strip()}); write the log without them")


def _check_rows(path: Path, sep: str) -> bool:
    """Refuse a text log whose rows pandas would misread without a word: a row cut short (a truncated file, or
    a damaged row) gets NaN, which reads as ``n/a``; a quote never closed swallows the rows after it into one
    field. Returns whether every row ends in one empty field more than the header (a trailing delimiter)."""
    import csv

    limit = csv.field_size_limit(2**31 - 1)  # extra columns may hold long text, as pandas reads it
    trailing = None
    try:
        with open(path, newline="", encoding="utf-8", errors="replace") as f:
            rows = csv.reader(f, delimiter=sep)
            n_columns = len(next(rows, []))
            line = rows.line_num + 1
            for row in rows:
                swallowed = (part for field in row if "\n" in field or "\r" in field
                             for part in field.splitlines()[1:])
                if any(part.count(sep) >= n_columns - 1 for part in swallowed):  # a row inside a field
                    raise DataFormatError(f"{path}: expected one frame per line, got a quote opened on line {line} "
                                          f"and closed only on line {rows.line_num}")
                if not any(field.strip() for field in row):  # blank lines pandas skips
                    line = rows.line_num + 1
                    continue
                if len(row) < n_columns:
                    last = f.read(1) == ""
                    raise DataFormatError(f"{path}: expected {n_columns} fields in every row, got {len(row)} in "
                                          + ("the last row (truncated file?)" if last else f"line {line}"))
                ends_empty = len(row) == n_columns + 1 and not row[-1].strip()
                trailing = ends_empty if trailing is None else trailing and ends_empty
                line = rows.line_num + 1
    except csv.Error as exc:
        raise DataFormatError(f"{path}: cannot read frame log ({exc})") from None
    finally:
        csv.field_size_limit(limit)
    return bool(trailing)


def validate_frames(df: pd.DataFrame, what: str = "frames") -> pd.DataFrame:
    """Check a frame log and return it in frame order with numeric columns.

    Parameters
    ----------
    df : DataFrame
        Must hold :data:`~bci_brake.recording.FRAME_COLUMNS`: ``frame`` (unique integers), ``t_sim``
        (finite seconds, non-decreasing in frame order), ``brake``/``throttle`` (in [0, 1]), ``steer``,
        ``speed``, ``lead_brake_light``, ``trigger`` (numeric).
    what : str
        Name used in error messages.

    Returns
    -------
    frames : DataFrame
        A copy sorted by ``frame`` with a fresh index; ``frame`` is int64, the other schema columns float64.

    Raises
    ------
    ValidationError
        Missing or repeated columns, non-numeric values (durations are read as seconds, date-times are refused),
        duplicate frames, non-finite or decreasing ``t_sim``, pedals outside [0, 1].
    """
    if not isinstance(df, pd.DataFrame):  # e.g. the log's path, which bci_brake.io.read_frames reads
        raise ValidationError(f"{what}: expected a frame-log DataFrame (bci_brake.io.read_frames), got "
                              f"{type(df).__name__}")
    repeated = df.columns[df.columns.duplicated()]
    if len(repeated):  # a text file's repeats pandas renames (t_sim.1); a hand-built frame keeps them
        raise ValidationError(f"{what}: expected unique column names, got {repeated[0]!s} more than once")
    missing = describe_missing(FRAME_COLUMNS, df.columns)
    if missing:
        raise ValidationError(f"{what}: expected frame-log columns {', '.join(FRAME_COLUMNS)}, got {missing}")
    if len(df) == 0:
        raise ValidationError(f"{what}: expected at least one frame, got 0 rows")
    out = df.copy()
    for col in FRAME_COLUMNS:
        if pd.api.types.is_datetime64_any_dtype(out[col]):
            raise ValidationError(f"{what}: expected {col} in seconds, got date-times (subtract the first one and "
                                  "convert to seconds)")
        # numpy or Arrow durations (kind "m"; only numpy's pass is_timedelta64_dtype): pd.to_numeric would give
        # nanoseconds, or NaN for Arrow's other units
        if out[col].dtype.kind == "m":
            out[col] = out[col].dt.total_seconds()
        values = pd.to_numeric(out[col], errors="coerce")
        bad = out[col].notna() & values.isna()
        if bad.any():
            raise ValidationError(f"{what}: expected numeric {col}, got {out[col][bad].iloc[0]!r}")
        out[col] = values.astype(float)
    frame, t_sim = out["frame"].to_numpy(), out["t_sim"].to_numpy()
    # named with their row, before the sort: "non-integer values" did not say a frame was missing (n/a)
    check_rows(~np.isfinite(frame) | (frame != np.round(frame)), frame, f"{what}: frame", "integer frame numbers")
    check_rows(~np.isfinite(t_sim), t_sim, f"{what}: t_sim", "finite seconds")
    out["frame"] = frame.astype(np.int64)
    out = out.sort_values("frame", kind="stable").reset_index(drop=True)
    dups = out["frame"][out["frame"].duplicated()]
    if len(dups):
        raise ValidationError(f"{what}: expected unique frame numbers, got duplicate frame {dups.iloc[0]}")
    t_sim = out["t_sim"].to_numpy()
    if np.any(np.diff(t_sim) < 0):
        i = int(np.flatnonzero(np.diff(t_sim) < 0)[0]) + 1
        raise ValidationError(
            f"{what}: expected t_sim non-decreasing in frame order, got {t_sim[i]:g} s after {t_sim[i - 1]:g} s "
            f"at frame {out['frame'].iloc[i]}"
        )
    for col in _PEDAL_COLUMNS:
        v = out[col].to_numpy()
        if np.any((v < 0) | (v > 1)):
            raise ValidationError(
                f"{what}: expected {col} in [0, 1], got range [{np.nanmin(v):g}, {np.nanmax(v):g}]"
            )
    return out
