"""Frame labels for the driving trainer: a torch ``Dataset`` and the human-brake loss L_hb.

The trainer's human-intention head is trained with (Duan et al., BCIMM '24)::

    L_hb = λ_EEG · BCE(I_EEG) + λ_b · BCE(I_brake)

where I_EEG comes from an EEG classifier and I_brake from the pedal. A labels file from
:func:`bci_brake.label_frames` / ``bci-brake label`` holds both per simulator frame. Not every frame has a usable
EEG label: frames outside the recording and frames without enough EEG before them carry ``p_eeg`` NaN and
``i_eeg`` 0 (an int8 column stays binary); windows flagged as artifacts keep their score and decision, so their
``i_eeg`` may be 1. All of them have ``quality != "ok"``, and the ``valid_eeg`` mask — not ``i_eeg`` — says
whether a frame's EEG label may be trusted; :func:`human_brake_loss` leaves invalid frames out of the EEG term.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np
import pandas as pd
import torch
from torch.nn import functional as F

from .labeling import check_qualities, read_labels
from .validation import (
    ValidationError,
    check_columns_once,
    check_flag,
    check_rows,
    column_numbers,
    describe_missing,
    is_finite_number,
    shown,
)

#: Columns the dataset needs from a labels table.
REQUIRED_COLUMNS = ("frame", "p_eeg", "i_eeg", "i_brake", "quality")
#: Columns that name a frame's recording.
RECORDING_COLUMNS = ("subject", "session", "run")


class FrameLabelDataset(torch.utils.data.Dataset):
    """One item per labelled simulator frame, as tensors ready for a ``DataLoader``.

    Parameters
    ----------
    labels : str, path-like or DataFrame
        A labels file (``.parquet``/``.csv``) or table with at least :data:`REQUIRED_COLUMNS` (``quality`` one of
        :data:`~bci_brake.labeling.QUALITIES`), one row per frame of each recording, in the order frames should be
        served (the file's order: subject, session, run, frame).
    soft : bool
        ``target_eeg`` is the probability ``p_eeg`` (soft targets, the default) or the decision ``i_eeg``. With
        a model calibrated to each driver (``bci-brake train`` on continuous recordings, see
        :mod:`bci_brake.driver_calibration`) ``p_eeg`` is a probability of brake intention at the frame rate of
        continuous driving, so soft targets carry how sure the EEG is, where ``i_eeg`` keeps only the detector's
        decision at its false-alarm budget.

    Notes
    -----
    Each item is a dict of 0-d tensors:

    - ``recording`` (int64): index into :attr:`recordings` of the frame's recording — frame numbers restart in
      each recording of a :func:`~bci_brake.labeling.label_dataset` file, so ``(recording, frame)`` is what
      joins an item to the simulator state;
    - ``frame`` (int64): the simulator frame number;
    - ``i_eeg``, ``i_brake`` (float32): 0/1 brake intention from EEG and from the pedal;
    - ``p_eeg`` (float32): EEG brake-intention probability, 0 where it could not be computed;
    - ``target_eeg`` (float32): ``p_eeg`` when `soft`, else ``i_eeg``;
    - ``valid_eeg`` (bool): ``quality == "ok"`` and a finite ``p_eeg`` — the mask of trustworthy EEG labels.

    The default ``DataLoader`` collation stacks them into ``(batch,)`` tensors, the ``labels`` argument of
    :func:`human_brake_loss`.

    Attributes
    ----------
    recordings : list of tuple of str
        ``(subject, session, run)`` of each recording, in the table's order of first appearance (the columns a
        table lacks read as ``""``; a table without any is one recording).
    """

    def __init__(self, labels, soft: bool = True):
        df = read_labels(labels) if isinstance(labels, str | os.PathLike) else labels
        if not isinstance(df, pd.DataFrame):
            raise ValidationError(f"labels: expected a path or a DataFrame, got {type(labels).__name__}")
        missing = describe_missing(REQUIRED_COLUMNS, df.columns)
        if missing:
            raise ValidationError(f"labels: expected columns {', '.join(REQUIRED_COLUMNS)}, got {missing}")
        # a frame column twice made every item's frame a pair; a subject twice failed in pandas
        check_columns_once(df, REQUIRED_COLUMNS + RECORDING_COLUMNS)
        self.soft = check_flag(soft, "soft")
        p = column_numbers(df, "p_eeg")
        finite = np.isfinite(p)
        check_rows(finite & ((p < 0) | (p > 1)), p, "p_eeg", "probabilities in [0, 1]")
        quality = df["quality"].astype(str).to_numpy()
        # a quality the labels never hold ("OK", " ok") masked every frame: the EEG term then trained nothing
        check_qualities(quality)
        valid = finite & (quality == "ok")
        frame, i_eeg, i_brake = column_numbers(df, "frame"), column_numbers(df, "i_eeg"), column_numbers(df, "i_brake")
        check_rows(~np.isfinite(frame) | (frame != np.round(frame)), frame, "frame", "integer frame numbers")
        missing = np.isnan(i_eeg)  # allowed where the EEG label is masked out anyway
        check_rows((missing & valid) | (~missing & ~np.isin(i_eeg, (0.0, 1.0))), i_eeg, "i_eeg",
                   "0/1 (NaN only where p_eeg is not valid)")
        check_rows(~np.isin(i_brake, (0.0, 1.0)), i_brake, "i_brake", "0/1")
        # copies: pandas may hand out read-only buffers, which torch tensors must not alias
        self.valid_eeg = torch.tensor(valid)
        self.frame = torch.tensor(frame.astype(np.int64))
        self.p_eeg = torch.tensor(np.where(finite, p, 0.0), dtype=torch.float32)
        self.i_eeg = torch.tensor(np.where(missing, 0.0, i_eeg), dtype=torch.float32)
        self.i_brake = torch.tensor(i_brake, dtype=torch.float32)
        keys = pd.DataFrame({c: df[c].astype(str) if c in df.columns else "" for c in RECORDING_COLUMNS},
                            index=df.index)
        codes, uniques = pd.factorize(pd.MultiIndex.from_frame(keys))
        # one row per frame (the file contract): two runs or models of one recording stacked would serve each
        # frame twice, with targets that may disagree
        twice = pd.DataFrame({"recording": codes, "frame": frame}).duplicated().to_numpy()
        if twice.any():
            i = int(np.flatnonzero(twice)[0])
            where = " ".join(f"{c} {v!r}" for c, v in zip(RECORDING_COLUMNS, uniques[codes[i]]))
            # a whole number: ":g" named frame 1728003 "1.728e+06"
            raise ValidationError(f"labels: expected one row per frame of each recording, got frame {int(frame[i])} of "
                                  f"{where} more than once ({int(twice.sum())} rows like it)")
        self.recordings = [tuple(u) for u in uniques]
        self.recording = torch.tensor(codes.astype(np.int64))

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    def __getitem__(self, i) -> dict[str, torch.Tensor]:
        return {
            "recording": self.recording[i],
            "frame": self.frame[i],
            "i_eeg": self.i_eeg[i],
            "i_brake": self.i_brake[i],
            "p_eeg": self.p_eeg[i],
            "target_eeg": (self.p_eeg if self.soft else self.i_eeg)[i],
            "valid_eeg": self.valid_eeg[i],
        }


def human_brake_loss(
    eeg_logits: torch.Tensor,
    brake_logits: torch.Tensor,
    labels: dict[str, torch.Tensor],
    lambda_eeg: float = 1.0,
    lambda_brake: float = 1.0,
    soft: bool | None = None,
) -> torch.Tensor:
    """L_hb = λ_EEG · BCE(I_EEG) + λ_b · BCE(I_brake), with frames lacking a valid EEG label masked out.

    Parameters
    ----------
    eeg_logits, brake_logits : Tensor of float, shape (...)
        The trainer's human-intention logits for EEG intention and pedal braking, any shape equal to the
        label tensors' (e.g. ``(batch,)`` or ``(batch, time)``); the targets are converted to their dtype.
    labels : dict of Tensor
        A batch of :class:`FrameLabelDataset` items: ``i_eeg``, ``p_eeg``, ``i_brake``, ``valid_eeg`` (and
        ``target_eeg``), real tensors (integer and boolean ones are converted; complex ones are refused).
    lambda_eeg, lambda_brake : float
        Weights λ_EEG and λ_b.
    soft : bool, optional
        EEG target ``p_eeg`` (True) or ``i_eeg`` (False); None uses the batch's ``target_eeg`` (the
        dataset's `soft` choice) when present, else ``i_eeg``.

    Returns
    -------
    loss : Tensor, 0-d
        ``λ_EEG · mean over valid frames of BCE-with-logits(eeg_logits, target) + λ_b · mean over all frames of
        BCE-with-logits(brake_logits, i_brake)``. With no valid EEG frame in the batch the EEG term is 0 (and
        passes no gradient), so such batches train the brake head only; a batch of no frame gives 0.
    """
    for name, value in (("lambda_eeg", lambda_eeg), ("lambda_brake", lambda_brake)):
        number = value.item() if isinstance(value, torch.Tensor) and value.ndim == 0 else value  # a scheduled weight
        if not is_finite_number(number) or number < 0:
            raise ValidationError(f"{name}: expected a finite weight >= 0, got {shown(value)}")
    for name, logits in (("eeg_logits", eeg_logits), ("brake_logits", brake_logits)):
        if not isinstance(logits, torch.Tensor):
            raise ValidationError(f"{name}: expected a torch.Tensor, got {type(logits).__name__}")
        if not logits.is_floating_point():  # torch's BCE has no integer kernel: its error named neither argument
            raise ValidationError(f"{name}: expected a floating-point tensor of logits, got {logits.dtype}")
    if not isinstance(labels, Mapping):
        raise ValidationError(f"labels: expected a batch of FrameLabelDataset items (a mapping of tensors), got "
                              f"{type(labels).__name__}")
    if soft is None:
        target_key = "target_eeg" if "target_eeg" in labels else "i_eeg"
    else:  # checked: a string "False" would be true and train on p_eeg
        target_key = "p_eeg" if check_flag(soft, "soft") else "i_eeg"
    missing = describe_missing((target_key, "valid_eeg", "i_brake"), labels)
    if missing:
        raise ValidationError(f"labels: expected {target_key}, valid_eeg and i_brake, got {missing}")
    target = labels[target_key]
    valid = labels["valid_eeg"]
    i_brake = labels["i_brake"]
    for name, value in ((target_key, target), ("valid_eeg", valid), ("i_brake", i_brake)):
        if not isinstance(value, torch.Tensor):  # e.g. numpy columns of a labels table, not a DataLoader batch
            raise ValidationError(f"labels {name}: expected a torch.Tensor, got {type(value).__name__}")
        if value.is_complex():  # converted to its real part (valid_eeg: to "nonzero") with torch's warning only
            raise ValidationError(f"labels {name}: expected a real tensor (floats, integers or booleans), got "
                                  f"{value.dtype}")
    # a mask of another shape would broadcast: the EEG term would count each valid frame many times
    for name, value, ref, like in (("eeg_logits", eeg_logits, target, "the labels"),
                                   ("brake_logits", brake_logits, i_brake, "the labels"),
                                   ("labels valid_eeg", valid, eeg_logits, "eeg_logits")):
        if tuple(value.shape) != tuple(ref.shape):
            raise ValidationError(f"{name}: expected shape {tuple(ref.shape)} like {like}, got {tuple(value.shape)}")
    valid = valid.to(torch.bool)
    # Invalid frames are replaced before the BCE, not multiplied by 0 after it: a NaN or inf logit there must
    # poison neither the sum nor the gradient.
    zero = torch.zeros_like(eeg_logits)
    safe_logits = torch.where(valid, eeg_logits, zero)
    safe_target = torch.where(valid, target.to(eeg_logits.dtype), zero)
    bce_eeg = F.binary_cross_entropy_with_logits(safe_logits, safe_target, reduction="none")
    # summed in float32 at least: a float16 sum over ~100,000 frames overflowed to inf, though the mean is < 1
    total = torch.where(valid, bce_eeg, zero).sum(dtype=torch.promote_types(eeg_logits.dtype, torch.float32))
    eeg_term = (total / valid.sum().clamp(min=1)).to(eeg_logits.dtype)
    brake_term = (F.binary_cross_entropy_with_logits(brake_logits, i_brake.to(brake_logits.dtype))
                  if i_brake.numel() else brake_logits.sum())  # the mean of no frame is NaN: 0, as the EEG term's
    return lambda_eeg * eeg_term + lambda_brake * brake_term


__all__ = ["FrameLabelDataset", "human_brake_loss"]
