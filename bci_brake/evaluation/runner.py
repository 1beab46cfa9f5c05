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

from ..detection import step_samples
from ..driver_calibration import CALIBRATION_S, CALIBRATION_STEP_S
from ..threads import fixed_blas
from ..validation import ConfigError, ValidationError
from ..windows import WindowSet
from .schemes import EvaluationScheme, Fold


@dataclass
class EvalData:
    """What every fold reads (shipped once to each worker).

    Attributes
    ----------
    ws : WindowSet
        Event-locked windows of every subject (the training spec).
    segment : ndarray of int, shape (n_windows,)
        Recording index of each window.
    drives : list of Drive, or None
        Each recording's continuous EEG (volts, channels ``ws.ch_names``) and events (``online`` only): the
        training drives calibrate the bundle's scores, the held-out ones are scored.
    rec_subject : list of str
        Subject of each recording.
    reference : dict
        ``{subject: raw windows (n, n_channels, n_times)}``: unlabelled calibration windows (the first
        :data:`CALIBRATION_S` of the subject's first recording) given to re-centred models before they score
        that subject's windows in the ``within`` and ``cross`` schemes.
    """

    ws: WindowSet
    segment: np.ndarray
    drives: list | None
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
    scheme : EvaluationScheme
        What the fold scores: with :attr:`~.schemes.EvaluationScheme.scores_traces`, also the held-out drives
        every ``scheme.step_s`` seconds.
    data_key : str
        Which :class:`EvalData` of the shared mapping holds the pipeline's training windows (pipelines with their
        own ``windows`` section have their own); ignored when one EvalData is shared.
    """

    pipeline: str
    config: dict
    fold: Fold
    random_state: int
    scheme: EvaluationScheme
    data_key: str = ""


@fixed_blas()
def run_fold(task: FoldTask, data: EvalData | dict) -> dict:
    """Train on the fold's training windows and score its test side.

    Each test subject is scored separately. ``online``: the bundle is trained with the training subjects'
    drives (so it carries a new-driver score calibration) and calibrated to each held-out subject from the
    first seconds of its first recording (:meth:`~bci_brake.bundle.ModelBundle.calibrate`, unlabelled EEG,
    re-centring included); those seconds are never scored. ``within``/``cross``: a re-centred model first gets
    that subject's unlabelled calibration windows (:attr:`EvalData.reference`), never labels.

    Returns
    -------
    result : dict
        ``threshold``, ``n_train``, ``n_train_targets``, ``fit_s``, ``score_s``, ``model`` (bundle name),
        ``test`` (``subject``, ``t``, ``y``, ``p`` of the test windows) and, for ``online``, ``traces``: one
        ``{"recording": i, "t": [...], "p": [...], "threshold": thr}`` per held-out recording (t = scored
        instants, s; the calibration seconds of a subject's first recording left out), ``calibration``:
        ``{subject: {"center", "scale", "seconds"}}``, ``calibration_carries_evidence`` (False when the
        bundle's score calibration found no evidence in its training drivers' scores; None without one) and
        ``calibration_missing`` (why the bundle has no score calibration, from its card; None with one).

    The windows and drives carry every channel some pipeline reads; the bundle takes its own rows
    (:attr:`~bci_brake.bundle.ModelBundle.input_ch_names`).
    """
    from ..training import train

    if not isinstance(data, EvalData):
        data = data[task.data_key]
    fold = task.fold
    train_ws = data.ws.subset(fold.train)
    online = task.scheme.scores_traces
    trained_on = set(np.asarray(train_ws.subject).astype(str))
    t0 = time.perf_counter()
    try:
        bundle = train(train_ws, pipeline=task.config, random_state=task.random_state, progress=False,
                       drives=[d for d in data.drives if d.subject in trained_on] if online else None)
    except (ConfigError, ValidationError) as exc:  # training's message names no fold: say which failed
        raise type(exc)(f"{task.pipeline}, fold {fold.name}: {exc}") from exc
    fit_s = time.perf_counter() - t0
    test_ws = data.ws.subset(fold.test).select(bundle.ch_names, bundle.aux_ch_names)
    rows = _rows(data.ws.input_ch_names, bundle.input_ch_names)
    t0 = time.perf_counter()
    p = np.empty(len(test_ws))
    traces, calibration = [], {}
    recentred = bundle.recentres  # a model of one training subject too, as ModelBundle.calibrate re-centres it
    cal = bundle.score_calibration  # fitted with the bundle: the same for every held-out subject
    for subject in fold.test_subjects:
        mine = [i for i, s in enumerate(data.rec_subject) if s == subject]
        skip_s = 0.0
        if online:
            state = bundle.calibrate(data.drives[mine[0]].select(bundle.input_ch_names).eeg,
                                     name=f"sub-{subject} EEG")
            skip_s = cal.calibration_s if cal is not None else CALIBRATION_S
            if state is not None:
                calibration[subject] = {"center": state.center, "scale": state.scale, "seconds": state.seconds}
        elif recentred:
            bundle.set_reference(data.reference[subject][:, rows])
        m = test_ws.subject == subject
        p[m] = bundle.predict_proba(test_ws.X[m])
        if not online:
            continue
        step = step_samples(task.scheme.step_s, data.ws.sfreq)
        for k, i in enumerate(mine):
            eeg = data.drives[i].select(bundle.input_ch_names).eeg
            ends = np.arange(bundle.n_times - 1, eeg.shape[1], step)
            if k == 0:  # the calibration seconds are never scored
                ends = ends[ends / data.ws.sfreq >= skip_s]
            traces.append({"recording": i, "t": ends / data.ws.sfreq, "threshold": float(bundle.threshold),
                           "p": bundle.predict_proba_continuous(eeg, ends)})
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
        "calibration": calibration,
        "calibration_carries_evidence": cal.carries_evidence if online and cal is not None else None,
        # two training subjects, or a pipeline that fits none: p is then the training drivers' posterior
        "calibration_missing": (bundle.card.driver_calibration_missing or "none fitted")
        if online and cal is None else None,
    }


def _rows(have: list[str], want: list[str]) -> np.ndarray:
    """Indices of the rows `want` among `have`."""
    index = {n: i for i, n in enumerate(have)}
    return np.array([index[n] for n in want], dtype=np.intp)


__all__ = ["CALIBRATION_S", "CALIBRATION_STEP_S", "EvalData", "FoldTask", "run_fold"]
