"""The model card: what a bundle is — identity, inputs, preprocessing, decision rule and provenance.

:class:`ModelCard` is the one definition of ``card.json``: one field per key, in the file's key order, each with
its type and units. :meth:`ModelCard.from_dict` checks a card once, wherever it comes from (a bundle directory, a
server's ``GET /v1/models/{name}``, a hand-built dict); :meth:`ModelCard.to_dict` gives the JSON object back, key
for key. Nested parts (pipeline configuration, window spec, preprocessing, threshold rule, metrics, ...) stay
JSON objects: their own modules define them (:mod:`bci_brake.pipelines.config`,
:class:`~bci_brake.windows.WindowSpec`, :class:`~bci_brake.preprocessing.Preprocessor`,
:class:`~bci_brake.detection.DetectionRule`).
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..validation import ConfigError, ModelError, ValidationError, is_finite_number, shown

#: The card format this version writes, and the only one it reads (a card without ``format`` is of this one).
CARD_FORMAT = 1
#: Model names: a letter or digit first, then letters, digits, ``.``, ``_``, ``-``; at most 64 characters.
NAME_PATTERN = re.compile(r"\A[A-Za-z0-9][A-Za-z0-9._-]{0,63}\Z")  # \Z: "$" would also take a final newline


def scoring_needs(needs_reference: bool) -> str:
    """The card's ``recentering.scoring_needs`` of a model that does (or does not) need the scored subject's
    reference (:attr:`~bci_brake.bundle.ModelBundle.needs_reference`)."""
    if needs_reference:
        return "unlabelled windows of the scored subject: call ModelBundle.set_reference(X_raw) before scoring"
    return "none"


def check_model_name(name) -> str:
    """Return `name` when it is a valid model name (:data:`NAME_PATTERN`), else raise ValidationError."""
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise ValidationError(
            f"model name: expected letters, digits, '.', '_' or '-' (starting with a letter or digit, at most 64), "
            f"got {shown(name)}"  # bounded: a request's URL may name a model in kilobytes
        )
    return name


def _key(doc: str, default: Any = dataclasses.MISSING, **kwargs) -> Any:
    """A card field documented by `doc`; mutable defaults become factories (each card gets its own copy)."""
    if isinstance(default, (list, dict)):
        kwargs["default_factory"] = lambda: type(default)(default)
    elif default is not dataclasses.MISSING:
        kwargs["default"] = default
    return field(metadata={"doc": doc}, **kwargs)


@dataclass(frozen=True, kw_only=True)
class ModelCard:
    """The model card of a :class:`~bci_brake.bundle.ModelBundle` (``card.json``).

    Fields without a default are required; the others default to what a card written before the key existed
    means (no aux channels, EEG signals, no driver calibration, ...). ``window_s`` and ``context_s`` are read
    from ``window_spec`` (the one place that holds them) and written beside it for readers of the JSON.
    ``aux_preprocessing`` and ``cnn`` are left out of the JSON when None, as the trainer writes them only for
    models with aux channels and for CNNs.
    """

    format: int = _key("Card format version (:data:`CARD_FORMAT`).", CARD_FORMAT)
    name: str = _key("Model name (the registry folder; :data:`NAME_PATTERN`).")
    version: int = _key("Positive integer version (the registry sub-folder).")
    created: str | None = _key("When it was trained: ISO 8601, UTC, seconds.", None)
    pipeline: dict[str, Any] = _key("The pipeline configuration it was built from (``models/pipelines/*.yaml``).")
    ch_names: list[str] = _key("EEG channels of the raw windows, in row order.")
    aux_ch_names: list[str] = _key("Aux channels (e.g. ``EMG``), the rows after the EEG rows.", [])
    signals: str = _key("What the scores read: ``eeg``, ``emg`` or ``eeg+emg``.", "eeg")
    sfreq: float = _key("Rate of the raw windows the model takes, Hz.")
    model_sfreq: float | None = _key("The model's internal rate after decimation, Hz.", None)
    window_s: float = _key("Classified part of a window, s (``window_spec``'s).", init=False)
    context_s: float = _key("Filter context before it, s (``window_spec``'s).", init=False)
    n_times: int = _key("Samples per raw window: ``(context_s + window_s) * sfreq``.")
    window_spec: dict[str, Any] = _key("The windows it was trained on (:meth:`bci_brake.windows.WindowSpec.to_dict`).")
    preprocessing: dict[str, Any] = _key("The causal EEG preprocessing: its description and ``params``.")
    aux_preprocessing: dict[str, Any] | None = _key("The aux channels' preprocessing (models with aux channels).",
                                                     None)
    threshold: float = _key("``p_brake >= threshold`` is brake intention (``i_eeg = 1``).")
    threshold_method: str | None = _key("How the threshold was chosen: ``far``, ``youden`` or ``fixed``.", None)
    threshold_rule: dict[str, Any] = _key("The threshold and detection rule settings "
                                          "(:meth:`bci_brake.detection.DetectionRule.from_threshold_rule`).", {})
    classes: dict[str, str] = _key("Meaning of each class label (``0``, ``1``).", {})
    probability: str | None = _key("What ``p_brake`` means (posterior, or probability calibrated per driver).", None)
    driver_calibration: dict[str, Any] | None = _key(
        "The new-driver score calibration (:meth:`bci_brake.driver_calibration.ScoreCalibration.to_dict`).", None)
    driver_calibration_missing: str | None = _key("Why there is no driver calibration, when there is none.", None)
    subjects: list[str] = _key("Training subjects.", [])
    n_windows: dict[str, int] = _key("Training windows per class label.", {})
    data_fingerprint: str | None = _key("sha256 of the training windows, labels and subjects.", None)
    metrics: dict[str, Any] = _key("Inner cross-validation AUCs and the threshold's sensitivity and false alarms "
                                   "per minute.", {})
    recentering: dict[str, str] = _key("Re-centring ``method`` (``none`` or ``unsupervised``) and what scoring "
                                       "needs (``scoring_needs``).", {"method": "none", "scoring_needs": "none"})
    calibration: str | None = _key("Probability calibration of the estimator: ``none`` or ``sigmoid`` (Platt).",
                                   None)
    training: dict[str, Any] = _key("``random_state`` and ``duration_s`` of the training.", {})
    libraries: dict[str, str] = _key("Versions of bci_brake and the libraries it used.", {})
    simulated: bool | None = _key("True when trained on simulated data.", None)
    files: dict[str, str] = _key("sha256 of each weight file (``model.skops`` or ``model.pt``); empty until saved.")
    cnn: dict[str, Any] | None = _key("A CNN's fitted metadata (input scale, classes, training history, device).",
                                      None)

    def __post_init__(self):
        for key in ("window_s", "context_s"):
            object.__setattr__(self, key, float(self.window_spec[key]))

    # -- JSON ------------------------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d, name: str = "card", strict: bool = True) -> ModelCard:
        """The card of a JSON object, checked: required keys present, every value of its field's type.

        Parameters
        ----------
        d : dict
            A card as :meth:`to_dict` writes it; keys a card of an earlier version lacks take their defaults.
        name : str
            What `d` is, for error messages (e.g. the path of its ``card.json``).
        strict : bool
            Refuse keys this version does not know (a ``card.json`` on disk). False ignores them: a server of a
            later version may describe its models with more keys than this client reads. The keys of
            ``threshold_rule`` and the ``recentering`` method are checked either way: a client builds its
            detector and its re-centring from them, and a key it ignored would leave a default in its place.

        Raises
        ------
        ModelError
            Not an object, another format than :data:`CARD_FORMAT`, required keys missing, unknown keys (when
            `strict`), or a value of the wrong type; the message names the key.
        """
        if not isinstance(d, dict):
            raise ModelError(f"{name}: expected a JSON object, got {type(d).__name__}")
        if d.get("format", CARD_FORMAT) != CARD_FORMAT:  # first: another format's keys may differ or mean other things
            raise ModelError(f"{name}: expected format {CARD_FORMAT}, got {shown(d['format'])}")
        if missing := [k for k in REQUIRED_KEYS if k not in d]:
            raise ModelError(f"{name}: expected keys {', '.join(REQUIRED_KEYS)}, got a card without "
                             f"{', '.join(missing)}")
        if unknown := [k for k in d if k not in _HINTS]:
            if strict:
                raise ModelError(f"{name}: expected keys among {', '.join(_HINTS)}, got unknown "
                                 f"{', '.join(unknown)}")
            d = {k: v for k, v in d.items() if k in _HINTS}
        values = {k: _checked(v, _HINTS[k], k, name) for k, v in d.items()}
        if values["version"] < 1:
            raise ModelError(f"{name}: expected version as a positive integer, got {values['version']}")
        if not NAME_PATTERN.match(values["name"]):  # as the name setter: it goes into keys, labels and paths
            raise ModelError(f"{name}: expected name as a model name (letters, digits, '.', '_' or '-', starting "
                             f"with a letter or digit, at most 64), got {values['name']!r}")
        if not isinstance(values["pipeline"].get("name"), str):
            raise ModelError(f"{name}: expected pipeline as a configuration with a name, got "
                             f"{_shown(values['pipeline'])}")
        lengths = {}
        for key in ("window_s", "context_s"):
            spec = _checked(values["window_spec"].get(key), float, f"window_spec.{key}", name)
            if not (np.isfinite(spec) and (spec > 0 if key == "window_s" else spec >= 0)):  # NaN, inf: no n_times
                raise ModelError(f"{name}: expected window_spec.{key} as a "
                                 f"{'positive' if key == 'window_s' else 'non-negative'} finite number of seconds, "
                                 f"got {shown(spec)}")
            if key in values and values[key] != spec:
                raise ModelError(f"{name}: expected {key} equal to window_spec's {spec:g}, got {values[key]:g}")
            values.pop(key, None)
            lengths[key] = spec
        _check_consistent(values, lengths, name)
        return cls(**values)

    def to_dict(self) -> dict:
        """The JSON object of ``card.json``: every key in the file's order (``aux_preprocessing`` and ``cnn``
        only when set); ``from_dict(d).to_dict() == d`` for every card this version writes."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if not (f.name in _ONLY_WHEN_SET and getattr(self, f.name) is None)}

    # -- what readers ask of it ------------------------------------------------------------------------------
    @property
    def key(self) -> str:
        """``name@version``, as the HTTP API reports it."""
        return f"{self.name}@{self.version}"

    @property
    def input_ch_names(self) -> list[str]:
        """The rows of the model's raw windows: :attr:`ch_names` (EEG), then :attr:`aux_ch_names`."""
        return [*self.ch_names, *self.aux_ch_names]

    @property
    def signals_read(self) -> str:
        """:attr:`signals` as summaries name them: ``EEG``, ``EMG`` or ``EEG and EMG``."""
        return {"eeg": "EEG", "emg": "EMG", "eeg+emg": "EEG and EMG"}.get(self.signals, self.signals)

    @property
    def recentering_method(self) -> str:
        """``none`` or ``unsupervised`` (a re-centred model, adapted to each subject from unlabelled windows)."""
        return self.recentering.get("method", "none")

    def summary(self, path=None) -> dict:
        """The short form of the card that listings show (``bci-brake models list``, ``GET /v1/models``).

        Parameters
        ----------
        path : path-like, optional
            The bundle directory, added as ``path``.
        """
        out = {
            "name": self.name,
            "version": self.version,
            "model": self.key,
            "pipeline": self.pipeline["name"],
            "created": self.created,
            "n_channels": len(self.ch_names),
            "aux_ch_names": list(self.aux_ch_names),
            "sfreq": self.sfreq,
            "threshold": self.threshold,
            "threshold_method": self.threshold_method,
            "inner_cv_auc": self.metrics.get("inner_cv_auc_mean"),
            "subjects": self.subjects,
            "simulated": self.simulated,
            "recentering": self.recentering_method,
        }
        if path is not None:
            out["path"] = str(path)
        return out


#: Each card key's type (the dataclass annotations, resolved).
_HINTS = typing.get_type_hints(ModelCard)
#: Keys every card has held since the first format.
REQUIRED_KEYS = tuple(f.name for f in dataclasses.fields(ModelCard)
                      if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
#: Keys written only for some models (aux channels, CNNs).
_ONLY_WHEN_SET = ("aux_preprocessing", "cnn")
ModelCard.__doc__ += "\n    Attributes\n    ----------\n" + "".join(
    f"    {f.name} : {f.type}\n        {f.metadata['doc']}\n" for f in dataclasses.fields(ModelCard))

_WHAT = {str: "a string", bool: "true or false", int: "an integer", float: "a number", list: "a list",
         dict: "an object"}


def _shown(value) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text[:60] + '...' if len(text) > 60 else text}"


def _checked(value, hint, key: str, name: str):
    """`value` as the type `hint` (ints as floats for numbers), or a ModelError naming `key`."""
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType):  # ``X | None``
        if value is None:
            return None
        hint, args = args[0], typing.get_args(args[0])
    origin = typing.get_origin(hint) or hint
    item = args[-1] if args and args[-1] is not Any else None
    if origin in (int, float):  # numpy scalars count; bools are not numbers here
        kinds = (int, np.integer) if origin is int else (int, float, np.integer, np.floating)
        if isinstance(value, kinds) and not isinstance(value, bool):
            try:
                return origin(value)
            except OverflowError:  # JSON integers have no bound; float() refuses those past 1.8e308
                raise ModelError(f"{name}: expected {key} as {_WHAT[origin]} within float range, got "
                                 f"{_shown(value)}") from None
    elif isinstance(value, origin) and (item is None or all(
            isinstance(v, item) for v in (value.values() if origin is dict else value))):
        return value
    what = _WHAT[origin] + (f" of {_WHAT[item].split(' ', 1)[1]}s" if item is not None else "")
    raise ModelError(f"{name}: expected {key} as {what}, got {_shown(value)}")


def _check_consistent(values: dict, lengths: dict, name: str) -> None:
    """Refuse a card whose values cannot describe a working model (e.g. one edited by hand): the rate, the
    window length in samples, the threshold and its detection rule, the re-centring method, the channels and the
    driver calibration; and
    the metrics that listings show as numbers."""
    sfreq = values["sfreq"]
    if not (np.isfinite(sfreq) and sfreq > 0):
        raise ModelError(f"{name}: expected sfreq as a positive rate in Hz, got {sfreq!r}")
    samples = (lengths["context_s"] + lengths["window_s"]) * sfreq
    if not np.isfinite(samples):  # finite lengths and rate, their product past float range
        raise ModelError(f"{name}: expected n_times ((context_s + window_s) × sfreq) as a finite number of samples, "
                         f"got {shown(samples)}")
    n_times = int(round(samples))
    if values["n_times"] != n_times:
        raise ModelError(f"{name}: expected n_times {n_times} ((context_s + window_s) × sfreq), got "
                         f"{values['n_times']}")
    if not 0.0 <= values["threshold"] <= np.nextafter(1.0, 2.0):  # one step past 1: above every score; NaN fails
        raise ModelError(f"{name}: expected threshold as a probability in [0, 1], got {values['threshold']!r}")
    rows = [*values["ch_names"], *values.get("aux_ch_names", [])]
    if len(set(rows)) != len(rows):
        twice = sorted({c for c in rows if rows.count(c) > 1})
        raise ModelError(f"{name}: expected distinct channel names, got {', '.join(twice)} twice")
    _check_threshold_rule(values.get("threshold_rule", {}), name)
    _check_recentering(values, name)
    for key in _NUMBER_METRICS:  # listings format them as numbers (models list, show; GET /v1/models)
        value = values.get("metrics", {}).get(key)
        if value is not None:  # within float range too: formatting a 400-digit integer raised OverflowError
            _checked(value, float, f"metrics.{key}", name)
    if values.get("driver_calibration") is not None:
        _check_driver_calibration(values["driver_calibration"], name)


def _check_threshold_rule(rule: dict, name: str) -> None:
    """Refuse a threshold rule that ``train`` would not have written, by the check its rules pass: one whose
    detector cannot be built (labels, streams and live sessions build it from the card once they score: a step_s
    given as text was a ValueError after a whole dataset was scored), or with keys its method does not have (a
    misspelt ``refractory_s`` was ignored for its default)."""
    from ..pipelines.config import validate_threshold

    try:
        if rule:  # a card of an earlier version may hold none: the default detector
            validate_threshold(rule, "threshold_rule")
    except ConfigError as exc:
        raise ModelError(f"{name}: {exc}" if str(exc).startswith("threshold_rule:")
                         else f"{name}: threshold_rule: {exc}") from None


def _check_recentering(values: dict, name: str) -> None:
    """Refuse a re-centring method that is not one of the pipelines': a typo was read as ``none``, so a
    re-centred model was never re-centred to a new driver."""
    from ..pipelines.config import RECENTERING

    method = values.get("recentering", {}).get("method", "none")
    if method not in RECENTERING:
        raise ModelError(f"{name}: recentering: expected method as one of {', '.join(RECENTERING)}, got "
                         f"{shown(method)}")


#: Metrics that listings show as numbers (null where unknown).
_NUMBER_METRICS = ("inner_cv_auc_mean", "inner_cv_auc_sd", "threshold_sensitivity", "threshold_far_per_min")
#: Driver-calibration values that divide or scale the scores (seconds, steps, the spread and the slope).
_POSITIVE_CALIBRATION = ("calibration_s", "step_s", "scale", "slope")


def _check_driver_calibration(cal: dict, name: str) -> None:
    """Refuse a driver calibration without every :class:`~bci_brake.driver_calibration.ScoreCalibration` key or
    with values that cannot calibrate: scores read them as they are (text fails at the first score, a scale of 0
    makes every p 1)."""
    from ..driver_calibration import ScoreCalibration

    if missing := [k for k in ScoreCalibration.__dataclass_fields__ if k not in cal]:
        raise ModelError(f"{name}: driver_calibration: expected keys {', '.join(ScoreCalibration.__dataclass_fields__)}"
                         f", got one without {', '.join(missing)}")
    for key in ScoreCalibration.__dataclass_fields__:
        value = cal[key]
        if key == "n_drivers":
            ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1
            what = "a positive integer"
        elif key == "threshold":  # as the card's own threshold: one step past 1 lies above every score
            ok, what = is_finite_number(value) and 0.0 <= value <= np.nextafter(1.0, 2.0), "a probability in [0, 1]"
        elif key in _POSITIVE_CALIBRATION:
            ok, what = is_finite_number(value) and value > 0, "a positive finite number"
        else:
            ok, what = is_finite_number(value), "a finite number"
        if not ok:
            raise ModelError(f"{name}: driver_calibration: expected {key} as {what}, got {shown(value)}")


def input_ch_names(card: ModelCard | dict) -> list[str]:
    """:attr:`ModelCard.input_ch_names` of a card or its JSON object (e.g. a server's: keys unknown to this
    version are ignored)."""
    return (card if isinstance(card, ModelCard) else ModelCard.from_dict(card, strict=False)).input_ch_names


def shown_threshold(threshold: float | None) -> str:
    """`threshold` in 4 significant digits, or in as many more as keep one below 1 apart from 1: 0.99999 shown as
    1 would read as a threshold that only a score of exactly 1 reaches; ``—`` where there is none (None or NaN)."""
    if threshold is None or threshold != threshold:
        return "—"
    digits = 4
    while threshold < 1 and f"{threshold:.{digits}g}" == "1":
        digits += 1
    return f"{threshold:.{digits}g}"
