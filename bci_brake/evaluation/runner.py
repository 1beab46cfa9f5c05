"""One fold of an evaluation, run in a worker: train through :func:`bci_brake.train`, score through the bundle.

Nothing here touches an estimator: the fold fits a :class:`~bci_brake.bundle.ModelBundle` on the training
windows (the threshold is chosen inside that training set) and scores the test windows with
``bundle.predict_proba`` — and, for ``online``, the held-out recordings with ``bundle.predict_proba_continuous``
every ``step_s`` — the same calls serving makes, so the evaluation cannot drift from what users run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..detection import SCORING_STEP_S
from ..threads import fixed_blas
from ..windows import WindowSet
from .schemes import Fold

#: Unlabelled EEG (s) at the start of a held-out subject's first recording that re-centred models calibrate on.
CALIBRATION_S = 60.0
#: Spacing (s) of the calibration windows.
CALIBRATION_STEP_S = 1.0


@dataclass
class EvalData:
    """What every fold reads (shipped once to each worker).

    Attributes
    ----------
    ws : WindowSet
        Event-locked windows of every subject (the training spec).
    segment : ndarray of int, shape (n_windows,)
        Recording index of each window.
    eeg : list of ndarray, shape (n_channels, n_samples) each, or None
        Continuous EEG in volts of each recording, channels ``ws.ch_names`` (``online`` only).
    rec_subject : list of str
        Subject of each recording.
    reference : dict
        ``{subject: raw windows (n, n_channels, n_times)}``: unlabelled calibration windows (the first
        :data:`CALIBRATION_S` of the subject's first recording) given to re-centred models before they score
        that subject, as a live session would calibrate.
    """

    ws: WindowSet
    segment: np.ndarray
    eeg: list[np.ndarray] | None
    rec_subject: list[str]
    reference: dict


@dataclass(frozen=True)
class FoldTask:
    """One (pipeline, fold) to run.

    Attributes
    ----------
    pipeline : str
        Name of the pipeline (labels the results).
    config : dict
        Its validated configuration, passed to :func:`bci_brake.train` as is, so workers need no YAML files.
    fold : Fold
    random_state : int
    step_s : float
        Trace step of the online scheme, seconds.
    """

    pipeline: str
    config: dict
    fold: Fold
    random_state: int
    step_s: float = SCORING_STEP_S


@fixed_blas()
def run_fold(task: FoldTask, data: EvalData) -> dict:
    """Train on the fold's training windows and score its test side.

    Each test subject is scored separately; a re-centred model first gets that subject's unlabelled
    calibration windows (:attr:`EvalData.reference`), never labels.

    Returns
    -------
    result : dict
        ``threshold``, ``n_train``, ``n_train_targets``, ``fit_s``, ``score_s``, ``model`` (bundle name),
        ``test`` (``subject``, ``t``, ``y``, ``p`` of the test windows) and, for ``online``, ``traces``: one
        ``{"recording": i, "t": [...], "p": [...]}`` per held-out recording (t = scored instants, s).
    """
    from ..training import train

    fold = task.fold
    train_ws = data.ws.subset(fold.train)
    t0 = time.perf_counter()
    bundle = train(train_ws, pipeline=task.config, random_state=task.random_state, progress=False)
    fit_s = time.perf_counter() - t0
    test_ws = data.ws.subset(fold.test)
    t0 = time.perf_counter()
    p = np.empty(len(test_ws))
    traces = []
    step = max(1, int(round(task.step_s * data.ws.sfreq)))
    recentred = bundle.needs_reference  # checked once: it turns False after the first set_reference
    for subject in fold.test_subjects:
        if recentred:
            bundle.set_reference(data.reference[subject])
        m = test_ws.subject == subject
        p[m] = bundle.predict_proba(test_ws.X[m])
        if fold.scheme != "online":
            continue
        for i in (i for i, s in enumerate(data.rec_subject) if s == subject):
            ends = np.arange(bundle.n_times - 1, data.eeg[i].shape[1], step)
            traces.append({"recording": i, "t": ends / data.ws.sfreq,
                           "p": bundle.predict_proba_continuous(data.eeg[i], ends)})
    score_s = time.perf_counter() - t0
    return {
        "model": bundle.name,
        "threshold": float(bundle.threshold),
        "n_train": len(train_ws),
        "n_train_targets": int((train_ws.y == 1).sum()),
        "fit_s": fit_s,
        "score_s": score_s,
        "test": {"subject": test_ws.subject.tolist(), "t": test_ws.t, "y": test_ws.y, "p": p},
        "traces": traces,
    }


__all__ = ["CALIBRATION_S", "CALIBRATION_STEP_S", "EvalData", "FoldTask", "run_fold"]
