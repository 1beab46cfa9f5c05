"""The 60-channel EEG layout, cap aliases, and picking/reordering with clear errors.

The driving study records with a 64-electrode Quik-Cap style montage. Dropping the two cerebellar electrodes
(CB1, CB2) and the mastoids (M1, M2; kept as reference candidates) leaves the 60 scalp channels below, in the
cap's order with standard 10-05 names. Neuroscan exports the same names in upper case (FP1, FPZ, CZ, ...) and
adds HEO/VEO; :func:`canonical_name` maps those spellings onto the layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache

import numpy as np

from .threads import fixed_blas
from .validation import ChannelError, check_unique, describe_missing

#: The 60 EEG channels of the simulated and seed-study layout, in cap order.
EEG_60: tuple[str, ...] = (
    "Fp1", "Fpz", "Fp2", "AF3", "AF4",
    "F7", "F5", "F3", "F1", "Fz", "F2", "F4", "F6", "F8",
    "FT7", "FC5", "FC3", "FC1", "FCz", "FC2", "FC4", "FC6", "FT8",
    "T7", "C5", "C3", "C1", "Cz", "C2", "C4", "C6", "T8",
    "TP7", "CP5", "CP3", "CP1", "CPz", "CP2", "CP4", "CP6", "TP8",
    "P7", "P5", "P3", "P1", "Pz", "P2", "P4", "P6", "P8",
    "PO7", "PO5", "PO3", "POz", "PO4", "PO6", "PO8",
    "O1", "Oz", "O2",
)  # fmt: skip

#: Electrodes of a 64-channel cap that are not scalp EEG for this product (dropped on read).
DROPPED_CAP_CHANNELS: tuple[str, ...] = ("GND", "REF", "CB1", "CB2")
#: Mastoids: recorded by many caps, not part of the 60, usable as a linked-mastoid reference.
MASTOIDS: tuple[str, ...] = ("M1", "M2")
#: Aux channels of the simulated recordings (and their MNE channel types).
AUX_TYPES: dict[str, str] = {
    "vEOG": "eog",
    "hEOG": "eog",
    "EMG": "emg",
    "brake": "misc",
    "gas": "misc",
    "lead_brake": "misc",
}

_EOG_ALIASES = {
    "veo": "vEOG", "veog": "vEOG", "eogv": "vEOG", "eog_v": "vEOG", "vertical eog": "vEOG",
    "heo": "hEOG", "heog": "hEOG", "eogh": "hEOG", "eog_h": "hEOG", "horizontal eog": "hEOG",
}  # fmt: skip
# Older 10-20 names still found on caps and in exports.
_OLD_NAMES = {"t3": "T7", "t4": "T8", "t5": "P7", "t6": "P8"}
_CANONICAL = {name.lower(): name for name in (*EEG_60, *MASTOIDS, *AUX_TYPES)}


def canonical_name(name: str) -> str:
    """Map a recorded channel name to its canonical spelling.

    Case-insensitive for the layout, mastoids and aux channels (``"FPZ"`` → ``"Fpz"``, ``"emg"`` → ``"EMG"``) and
    for the other electrodes of the standard 10-05 montage (``"IZ"`` → ``"Iz"``, as the readers name them), maps
    Neuroscan ``HEO``/``VEO`` and other EOG spellings to ``hEOG``/``vEOG``, and the old 10-20 names
    T3/T4/T5/T6 to T7/T8/P7/P8. Strips an ``"EEG "`` prefix as EDF exports write it. Unknown names are returned
    stripped but otherwise unchanged.
    """
    stripped = name.strip()
    key = stripped.lower()
    if key.startswith("eeg "):
        key = key[4:].strip()
        stripped = stripped[4:].strip()
    if key in _CANONICAL:
        return _CANONICAL[key]
    if key in _OLD_NAMES:
        return _OLD_NAMES[key]
    if key in _EOG_ALIASES:
        return _EOG_ALIASES[key]
    return position_names().get(key, stripped)


@cache
def position_names() -> dict[str, str]:
    """Lower-case name → spelling of the electrodes of the standard 10-05 montage (MNE is imported the first
    time a name outside the layout is looked up)."""
    return {n.lower(): n for n in standard_montage().ch_names}


def is_dropped(name: str) -> bool:
    """True for GND/REF/CB1/CB2, which never enter a recording's channel set."""
    return name.strip().upper() in DROPPED_CAP_CHANNELS


def is_eog(name: str) -> bool:
    """True for names that denote an EOG channel."""
    return canonical_name(name) in ("vEOG", "hEOG") or "eog" in name.lower()


def standard_montage():
    """The standard 10-05 montage (``colin27_1005`` in recent MNE, ``standard_1005`` before)."""
    import mne

    builtin = mne.channels.get_builtin_montages()
    return mne.channels.make_standard_montage("colin27_1005" if "colin27_1005" in builtin else "standard_1005")


def pick_indices(available: Sequence[str], wanted: Sequence[str], what: str = "recording") -> np.ndarray:
    """Indices into `available` that give the channels of `wanted`, in `wanted`'s order.

    Names are compared after :func:`canonical_name`, so case and cap spellings do not matter. Extra channels in
    `available` are ignored.

    Raises
    ------
    ChannelError
        When `available` or `wanted` has duplicates (after canonicalisation) or `available` lacks some of
        `wanted`; the message lists the missing names.
    """
    canon = [canonical_name(n) for n in available]
    check_unique(canon, what=f"{what} channels")
    index = {n: i for i, n in enumerate(canon)}
    wanted_canon = [canonical_name(n) for n in wanted]
    check_unique(wanted_canon, what="requested channels")  # a repeated name would silently duplicate a row
    if any(n not in index for n in wanted_canon):
        got = sum(n in index for n in wanted_canon)
        raise ChannelError(
            f"{what}: expected {len(wanted_canon)} channels, got {got}: {describe_missing(wanted_canon, index)}"
        )
    return np.array([index[n] for n in wanted_canon], dtype=np.intp)


@fixed_blas()  # the interpolation is a large matrix product
def pick_layout(raw, ch_names: Sequence[str], interpolate_missing: bool = False):
    """Return a copy of `raw` holding exactly `ch_names`, in that order (the model's order).

    Parameters
    ----------
    raw : mne.io.BaseRaw
        Recording with EEG channels under any cap spelling; extra channels are ignored.
    ch_names : sequence of str
        Target channel order (e.g. a model card's ``ch_names``).
    interpolate_missing : bool
        When True, channels absent from `raw` are added flat, marked bad and interpolated from their
        neighbours with spherical splines (needs positions). When False, missing channels raise.

    Returns
    -------
    raw : mne.io.BaseRaw
        A new object; `raw` is not modified.
    """
    import mne

    raw = raw.copy()
    rename = {n: canonical_name(n) for n in raw.ch_names if canonical_name(n) != n}
    if rename:
        check_unique([canonical_name(n) for n in raw.ch_names], what="recording channels")
        raw.rename_channels(rename)
    wanted = [canonical_name(n) for n in ch_names]
    check_unique(wanted, what="requested channels")
    missing = [n for n in wanted if n not in raw.ch_names]
    if missing and interpolate_missing:
        info = mne.create_info(missing, raw.info["sfreq"], "eeg")
        filler = mne.io.RawArray(np.zeros((len(missing), raw.n_times)), info, verbose="error")
        raw.add_channels([filler], force_update_info=True)
        raw.set_montage(standard_montage(), on_missing="ignore", verbose="error")
        unplaced = [ch["ch_name"] for ch in raw.info["chs"] if not np.isfinite(ch["loc"][:3]).all()]
        if set(missing) & set(unplaced):
            raise ChannelError(f"ch_names: expected channels of the standard 10-05 cap to interpolate, got "
                               f"{', '.join(n for n in missing if n in unplaced)} without a known position")
        # channels without a position (e.g. EOG typed as EEG) cannot feed the interpolation: extra ones are
        # dropped, requested ones kept aside as misc meanwhile
        kept = [n for n in unplaced if n in wanted and raw.get_channel_types(picks=[n])[0] == "eeg"]
        raw.pick([n for n in raw.ch_names if n not in unplaced or n in wanted])
        if kept:
            raw.set_channel_types(dict.fromkeys(kept, "misc"), verbose="error")
        raw.info["bads"] = sorted(set(raw.info["bads"]) | set(missing))
        raw.interpolate_bads(reset_bads=True, verbose="error")
        if kept:
            raw.set_channel_types(dict.fromkeys(kept, "eeg"), verbose="error")
    elif missing:
        pick_indices(raw.ch_names, wanted)  # raises with the uniform message
    return raw.reorder_channels(wanted)
