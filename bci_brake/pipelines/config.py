"""Pipeline configurations: ``models/pipelines/<name>.yaml`` → validated config → sklearn estimator.

A pipeline file names a fixed set of steps (never an importable path, so a YAML file cannot run code)::

    name: riemann-xdawn-ts
    description: ...
    citation: ...
    preprocessing: {l_freq: 0.5, h_freq: 15.0}     # optional, merged over the Preprocessor defaults
    steps:
      - name: XdawnCovariances
        parameters: {nfilter: 4, estimator: oas}
      - name: TangentSpace
      - name: LogisticRegression
        parameters: {class_weight: balanced}
    recentering: none        # or unsupervised (covariance pipelines: re-centring; CNNs: Euclidean alignment)
    calibration: none        # or sigmoid (Platt scaling on inner folds)
    threshold: {method: far, far_per_min: 1.0}   # or {method: youden} or {method: fixed, value: 0.5}
    inner_cv: {n_splits: 5}
    training: {...}          # CNN pipelines only: CNNClassifier training parameters
    aux_ch_names: [EMG]      # optional aux channels the model reads after its EEG rows (default none)
    eeg_channels: all        # or none: a model of aux channels alone (emg-envelope)
    aux_preprocessing: {l_freq: 20.0, envelope_hz: 10.0}   # optional, over the EMGEnvelope defaults
    windows:                 # optional training windows over WindowSpec() (offsets_s, window_s, context_s, labels)
      labels: {target_end: pedal}

Each step turns one kind of data into another (raw-model-input ``epochs`` → ``spd`` matrices → ``features``
→ probabilities); the chain is checked when the file is read, so a wrong order is a :class:`ConfigError`
naming the step, not a failure deep inside ``fit``.
"""

from __future__ import annotations

import copy
import inspect
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..detection import SCORING_STEP_S, DetectionRule
from ..validation import ConfigError, as_float, is_finite_number, is_real_number, shown

#: Environment variable naming a folder of pipeline YAML files that replaces ``models/pipelines``.
PIPELINES_ENV = "BCI_BRAKE_PIPELINES"

TOP_LEVEL_KEYS = (
    "name", "description", "citation", "preprocessing", "steps", "recentering", "calibration", "threshold",
    "inner_cv", "training", "aux_ch_names", "eeg_channels", "aux_preprocessing", "windows",
)  # fmt: skip
EEG_CHANNELS = ("all", "none")
AUX_PREPROCESSING_KEYS = ("l_freq", "order", "envelope_hz", "envelope_order")
WINDOW_KEYS = ("window_s", "context_s", "offsets_s", "labels")
#: Keys of a pyRiemann ``metric`` given as a mapping (one metric per operation), per step: pyRiemann needs each
#: of them and ignores any other (a ``distance`` given to TangentSpace changed nothing).
PYRIEMANN_METRIC_KEYS = {"TangentSpace": ("mean", "map"), "MDM": ("mean", "distance")}
#: Step parameters the pipeline config sets itself: the aux rows from ``aux_ch_names``, the rate from the model.
_INJECTED = ("random_state", "n_aux", "sfreq")
PREPROCESSING_KEYS = ("l_freq", "h_freq", "order", "reference", "model_sfreq", "baseline_s")
RECENTERING = ("none", "unsupervised")
CALIBRATION = ("none", "sigmoid")
THRESHOLD_METHODS = ("far", "youden", "fixed")
#: Detector a ``far`` threshold is measured with (trace step in s, refractory s, steps in a row): the defaults of
#: the live detection rule (:class:`~bci_brake.detection.DetectionRule`) and of ``bci-brake evaluate --scheme
#: online``.
FAR_DETECTOR = {"step_s": SCORING_STEP_S, "refractory_s": DetectionRule.refractory_s,
                "k_consecutive": DetectionRule.k_consecutive, "evidence_s": DetectionRule.evidence_s,
                "cusum_ref": DetectionRule.cusum_ref}  # fmt: skip
#: The keys of a threshold rule of each method (:func:`validate_threshold`; a card's ``threshold_rule``).
THRESHOLD_RULE_KEYS = {"far": ("method", "far_per_min", *FAR_DETECTOR), "youden": ("method",),
                       "fixed": ("method", "value")}
#: Default target false-alarm rate (per minute of normal driving) for ``threshold: {method: far}``.
DEFAULT_FAR_PER_MIN = 1.0


@dataclass(frozen=True)
class _Step:
    takes: str
    gives: str
    factory: Callable[[], type]


def _xdawn_cov():
    from .riemann import BatchedXdawnCovariances

    return BatchedXdawnCovariances


def _tangent_space():
    from pyriemann.tangentspace import TangentSpace

    return TangentSpace


def _mdm():
    from pyriemann.classification import MDM

    return MDM


def _logreg():
    from sklearn.linear_model import LogisticRegression

    return LogisticRegression


def _lda():
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

    return LinearDiscriminantAnalysis


def _interval_means():
    from .lda import IntervalMeans

    return IntervalMeans


def _eeg_emg_features():
    from .fusion import EEGEMGFeatures

    return EEGEMGFeatures


def _stacked_eeg_emg():
    from .fusion import StackedEEGEMG

    return StackedEEGEMG


def _cnn():
    from .cnn import CNNClassifier

    return CNNClassifier


STEPS: dict[str, _Step] = {
    "XdawnCovariances": _Step("epochs", "spd", _xdawn_cov),
    "TangentSpace": _Step("spd", "features", _tangent_space),
    "MDM": _Step("spd", "proba", _mdm),
    "IntervalMeans": _Step("epochs", "features", _interval_means),
    "EEGEMGFeatures": _Step("epochs", "features", _eeg_emg_features),
    "StackedEEGEMG": _Step("epochs", "proba", _stacked_eeg_emg),
    "LogisticRegression": _Step("features", "proba", _logreg),
    "LinearDiscriminantAnalysis": _Step("features", "proba", _lda),
    "EEGNet": _Step("epochs", "proba", _cnn),
    "EEGInceptionERP": _Step("epochs", "proba", _cnn),
}
CNN_STEPS = ("EEGNet", "EEGInceptionERP")
#: Steps that read the aux rows (after the EEG) of the preprocessed windows.
AUX_STEPS = ("EEGEMGFeatures", "StackedEEGEMG")
_KIND_WORDS = {"epochs": "preprocessed windows", "spd": "covariance matrices", "features": "feature vectors",
               "proba": "probabilities"}


# -- files -------------------------------------------------------------------------------------------------------
def pipeline_dir() -> Path:
    """Folder of the shipped pipeline files: ``$BCI_BRAKE_PIPELINES`` or ``<repo>/models/pipelines``."""
    env = os.environ.get(PIPELINES_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "models" / "pipelines"


def list_pipelines() -> list[str]:
    """Names of the pipelines in :func:`pipeline_dir`, sorted."""
    folder = pipeline_dir()
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


def _pipeline_path(name: str) -> Path:
    """The YAML file `name` stands for: a path when it has a ``.yaml``/``.yml`` suffix (in any case, as saved on
    Windows or macOS) or a separator, else a shipped pipeline's file."""
    as_path = Path(name)
    if as_path.suffix.lower() in (".yaml", ".yml") or os.sep in name or "/" in name:
        if not as_path.is_file():
            why = "a folder" if as_path.is_dir() else "not found"
            raise ConfigError(f"pipeline: expected an existing YAML file, got {name!r} ({why})")
        return as_path
    path = pipeline_dir() / f"{name}.yaml"
    if not path.is_file():
        available = ", ".join(list_pipelines()) or f"none in {pipeline_dir()}"
        raise ConfigError(f"pipeline: expected one of {available}, got {name!r}")
    return path


def load_pipeline_config(pipeline: str | os.PathLike | Mapping) -> dict:
    """Read and validate a pipeline configuration.

    Parameters
    ----------
    pipeline : str, path or mapping
        A shipped pipeline name (``"riemann-xdawn-ts"``), a path to a YAML file, or an already parsed mapping.

    Returns
    -------
    config : dict
        The validated configuration with every optional section filled with its default (see the module
        docstring); JSON-ready, stored in model cards.

    Raises
    ------
    ConfigError
        Unknown pipeline (the message lists the available ones), YAML syntax errors, unknown keys, step names or
        parameters, wrong types, or steps in an impossible order.
    """
    if isinstance(pipeline, Mapping):
        raw, where = copy.deepcopy(dict(pipeline)), "pipeline"
    elif not isinstance(pipeline, str | os.PathLike):
        raise ConfigError(f"pipeline: expected a pipeline name, a YAML path or a mapping, got "
                          f"{type(pipeline).__name__}")
    else:
        import yaml

        path = _pipeline_path(os.fspath(pipeline))
        where = path.name
        try:
            text = path.read_text(encoding="utf-8")
            _refuse_duplicate_keys(text)
            raw = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            raise ConfigError(f"{where}: expected valid YAML, got a syntax error{at}: "
                              f"{getattr(exc, 'problem', None) or exc}") from None
        except UnicodeDecodeError as exc:  # a file saved in Latin-1 or another code page
            raise ConfigError(f"{where}: expected a UTF-8 text file, got byte 0x{exc.object[exc.start]:02x} at "
                              f"position {exc.start}, which is not UTF-8") from None
        if not isinstance(raw, dict):
            raise ConfigError(f"{where}: expected a mapping of pipeline settings, got {type(raw).__name__}")
        raw.setdefault("name", path.stem)
    return _validate(raw, where)


def _refuse_duplicate_keys(text: str) -> None:
    """Raise a YAML error naming a key given twice in one mapping of `text`: PyYAML's safe loader keeps the last
    value, so a second ``preprocessing:`` or ``parameters:`` would silently replace the first.

    Each mapping is checked as written, on the composed node tree (before merge keys, ``<<: *anchor``, add the
    entries a mapping may override); an anchored mapping is checked once however often it is referenced."""
    import yaml

    stack, checked = [yaml.compose(text, Loader=yaml.SafeLoader)], set()
    while stack:
        node = stack.pop()
        if node is None or id(node) in checked:
            continue
        checked.add(id(node))
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key, value in node.value:
                if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                    if (key.tag, key.value) in seen:
                        raise yaml.constructor.ConstructorError("while reading a mapping", node.start_mark,
                                                                f"found duplicate key {key.value!r}", key.start_mark)
                    seen.add((key.tag, key.value))
                stack += [key, value]
        elif isinstance(node, yaml.SequenceNode):
            stack += node.value


def _validate(raw: dict, where: str) -> dict:
    # key=str: YAML reads on, yes, null and numbers as keys of their own types, which sort beside no text
    unknown = sorted(set(raw) - set(TOP_LEVEL_KEYS), key=str)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; expected a subset of {list(TOP_LEVEL_KEYS)}")
    for key in ("name", "description", "citation"):
        if key in raw and not isinstance(raw[key], str):
            raise ConfigError(f"{where}: {key}: expected a string, got {type(raw[key]).__name__}")
    if "name" not in raw:
        raise ConfigError(f"{where}: name: expected a pipeline name, got none")
    steps = _validate_steps(raw.get("steps"), where)
    is_cnn = steps[0]["name"] in CNN_STEPS
    config = {
        "name": raw["name"],
        "description": raw.get("description", ""),
        "citation": raw.get("citation", ""),
        "preprocessing": _validate_preprocessing(raw.get("preprocessing") or {}, where),
        "steps": steps,
        "recentering": _choice(raw.get("recentering", "none"), RECENTERING, f"{where}: recentering"),
        "calibration": _choice(raw.get("calibration", "none"), CALIBRATION, f"{where}: calibration"),
        "threshold": validate_threshold(raw.get("threshold", {"method": "far"}), f"{where}: threshold",
                                        from_yaml=True),
        "inner_cv": _validate_inner_cv(raw.get("inner_cv") or {}, where),
        **_validate_inputs(raw, where),
    }
    needs_aux = any(s["name"] in AUX_STEPS for s in steps)
    if needs_aux != bool(config.get("aux_ch_names")):
        raise ConfigError(f"{where}: aux_ch_names: expected " + (f"aux channels for the {', '.join(AUX_STEPS)} steps, got none"
                          if needs_aux else f"none without an {' or '.join(AUX_STEPS)} step, got "
                          f"{config['aux_ch_names']}"))
    if config.get("eeg_channels") == "none" and any(s["name"] == "StackedEEGEMG" for s in steps):
        raise ConfigError(f"{where}: eeg_channels: expected 'all' for a StackedEEGEMG step (it stacks an EEG model "
                          f"and an EMG model), got 'none'")
    if config["recentering"] != "none" and not is_cnn and not any(STEPS[s["name"]].gives == "spd" for s in steps):
        raise ConfigError(f"{where}: recentering: expected 'none' for a pipeline without a covariance or CNN step, "
                          f"got {config['recentering']!r}")
    if is_cnn:
        if config["calibration"] != "none":
            raise ConfigError(f"{where}: calibration: expected 'none' for CNN pipelines (their softmax is trained "
                              f"with class-weighted cross-entropy), got {config['calibration']!r}")
        config["training"] = _check_ranges("training", _validate_params(
            "training", raw.get("training") or {}, _cnn_training_defaults(), where), TRAINING_RANGES, where)
        # by name only: a card trained on CUDA still loads on a CPU; null is no value, as for every setting (the
        # command line's --device may give it, the fit refuses it otherwise)
        if config["training"].get("device") is not None:
            from .cnn import check_device_name

            try:
                check_device_name(config["training"]["device"])
            except ConfigError as exc:
                raise ConfigError(f"{where}: training: {exc}") from None
    elif "training" in raw:
        raise ConfigError(f"{where}: training: expected only in CNN pipelines ({', '.join(CNN_STEPS)})")
    return config


def _validate_inputs(raw: dict, where: str) -> dict:
    """The input channels, aux preprocessing and training windows of a pipeline (defaults: EEG only, the
    shipped windows)."""
    from ..aux_preprocessing import AUX_PREPROCESSING, EMGEnvelope

    aux = _as_python(raw.get("aux_ch_names", []))
    if (not isinstance(aux, list) or not all(isinstance(a, str) and a in AUX_PREPROCESSING for a in aux)
            or len(set(aux)) != len(aux)):
        raise ConfigError(f"{where}: aux_ch_names: expected a list of distinct names among "
                          f"{', '.join(AUX_PREPROCESSING)}, got {aux!r}")
    eeg = _choice(raw.get("eeg_channels", "all"), EEG_CHANNELS, f"{where}: eeg_channels")
    if eeg == "none" and not aux:
        raise ConfigError(f"{where}: eeg_channels: expected 'all' for a pipeline without aux_ch_names, got 'none'")
    defaults = {k: v for k, v in EMGEnvelope().get_params().items() if k in AUX_PREPROCESSING_KEYS}
    aux_pre = _check_ranges("aux_preprocessing", _validate_params(
        "aux_preprocessing", raw.get("aux_preprocessing") or {}, defaults, where), AUX_PREPROCESSING_RANGES, where)
    if aux_pre and not aux:
        raise ConfigError(f"{where}: aux_preprocessing: expected only with aux_ch_names")
    windows = raw.get("windows") or {}
    if not isinstance(windows, Mapping) or set(windows) - set(WINDOW_KEYS):
        raise ConfigError(f"{where}: windows: expected a mapping with keys among {list(WINDOW_KEYS)}, got {windows!r}")
    # numpy values as Python ones, as in the other mappings (labels is a mapping of its own)
    windows = {k: {lk: _as_python(lv) for lk, lv in v.items()} if k == "labels" and isinstance(v, Mapping)
               else _as_python(v) for k, v in copy.deepcopy(dict(windows)).items()}
    try:
        pipeline_window_spec({"windows": windows})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: windows: {exc}") from None
    out = {"aux_ch_names": list(aux), "eeg_channels": eeg, "aux_preprocessing": aux_pre} if aux else {}
    # EEG-only pipelines keep the configs (and card digests) they had before aux channels existed
    return {**out, "windows": windows} if windows else out


def pipeline_window_spec(config: Mapping, base=None):
    """The training windows of a pipeline: `base` (default ``WindowSpec()``) with the config's ``windows``
    overrides (``labels`` merged key by key over the base's label definition).

    Returns
    -------
    spec : WindowSpec
    """
    from dataclasses import replace

    from ..events import LabelDefinition
    from ..windows import WindowSpec

    base = base or WindowSpec()
    over = dict(config.get("windows") or {})
    labels = over.pop("labels", None)
    if labels is not None:
        if not isinstance(labels, Mapping) or set(labels) - set(LabelDefinition.__dataclass_fields__):
            raise ConfigError(f"labels: expected keys among {sorted(LabelDefinition.__dataclass_fields__)}, "
                              f"got {labels!r}")
        try:
            over["labels"] = LabelDefinition.from_dict({**base.labels.to_dict(), **labels})
        except ConfigError as exc:  # the label's own message names the setting, not the section it is in
            raise ConfigError(f"labels: {exc}") from None
    if isinstance(over.get("offsets_s"), list):  # YAML's form; a number or a text is refused as it is given
        over["offsets_s"] = tuple(over["offsets_s"])
    return replace(base, **over)


def input_channels(config: Mapping, eeg_names) -> tuple[list[str], list[str]]:
    """``(ch_names, aux_ch_names)`` a pipeline reads: `eeg_names` (or none for ``eeg_channels: none``) and its
    aux channels."""
    return (list(eeg_names) if config.get("eeg_channels", "all") == "all" else []), list(config.get("aux_ch_names", []))


def pipeline_signals(config: Mapping) -> str:
    """What a pipeline's scores read: ``"eeg"`` (brain intention), ``"emg"`` or ``"eeg+emg"`` (the leg's
    movement too)."""
    kinds = (["eeg"] if config.get("eeg_channels", "all") == "all" else []) + (
        ["emg"] if "EMG" in config.get("aux_ch_names", []) else [])
    return "+".join(kinds)


def _choice(value, allowed, what):
    if value not in allowed:
        # calibration: no is False to YAML, which the message would show without saying why
        hint = " (YAML reads yes, no, on and off as booleans)" if isinstance(value, bool) else ""
        raise ConfigError(f"{what}: expected one of {', '.join(allowed)}, got {value!r}{hint}")
    return value


def validate_threshold(value, what: str = "threshold", from_yaml: bool = False) -> dict:
    """Normalise a threshold rule: ``"youden"``, ``"far"``, a number (fixed) or a mapping with ``method``.

    `from_yaml`: the rule is a pipeline's (read from its file, or given as the mapping such a file reads as), so a
    number that YAML read as text gets a hint on how to write it, as the pipeline's other settings do (not for a
    model card's JSON, ``train(threshold=...)`` or ``--threshold``).

    Returns
    -------
    rule : dict
        ``{"method": "far", "far_per_min": float, "step_s": float, "refractory_s": float, "k_consecutive": int,
        "evidence_s": float, "cusum_ref": float}``
        (alarms of a detector scoring every ``step_s``, see :class:`~bci_brake.detection.DetectionRule`),
        ``{"method": "youden"}`` or ``{"method": "fixed", "value": float}``.
    """
    if isinstance(value, bool):
        raise ConfigError(f"{what}: expected a method name, a number or a mapping, got {value!r}")
    if is_real_number(value):  # numpy scalars too (a probability read from an array)
        value = {"method": "fixed", "value": value}
    elif isinstance(value, str):
        value = {"method": value}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{what}: expected a method name, a number or a mapping, got {type(value).__name__}")
    method = _choice(value.get("method"), THRESHOLD_METHODS, f"{what}: method")
    hint = _number_text_hint if from_yaml else _no_hint
    allowed = set(THRESHOLD_RULE_KEYS[method])
    unknown = sorted(set(value) - allowed, key=str)
    if unknown:
        raise ConfigError(f"{what}: unknown keys {unknown} for method {method!r}; expected {sorted(allowed)}")
    if method == "far":
        far = value.get("far_per_min", DEFAULT_FAR_PER_MIN)
        if not is_finite_number(far) or not far > 0:  # finite: an integer past float range fails float()
            raise ConfigError(f"{what}: far_per_min: expected a positive finite number, got {shown(far)}"
                              + hint(far))
        rule = {"method": "far", "far_per_min": as_float(far)}
        for key, default in FAR_DETECTOR.items():
            rule[key] = _detector_setting(value.get(key, default), key, what, hint)
        try:
            DetectionRule.from_threshold_rule(rule)
        except ConfigError as e:
            raise ConfigError(f"{what}: {e}") from None
        return rule
    if method == "fixed":
        v = value.get("value")
        if not is_real_number(v) or not 0 <= v <= 1:
            raise ConfigError(f"{what}: value: expected a probability in [0, 1], got {v!r}"
                              + hint(v))
        return {"method": "fixed", "value": as_float(v)}
    return {"method": "youden"}


def _detector_setting(value, key: str, what: str, hint: Callable[..., str]):
    number = is_finite_number(value)
    if key == "k_consecutive":
        if not number or int(value) != value or value < 1:
            raise ConfigError(f"{what}: k_consecutive: expected a positive integer, got {value!r}"
                              + hint(value, integer=True))
        return int(value)
    positive = key == "step_s"
    if not number or not (value > 0 if positive else value >= 0):
        need = "a positive finite number" if positive else "a number >= 0"
        raise ConfigError(f"{what}: {key}: expected {need}, got {value!r}" + hint(value))
    return as_float(value)


#: Most inner folds: each is one more fit, and with fewer subjects than folds the time blocks of a short
#: recording hold a handful of windows each.
MAX_INNER_SPLITS = 20


def _validate_inner_cv(value, where):
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: inner_cv: expected a mapping, got {type(value).__name__}")
    unknown = sorted(set(value) - {"n_splits"}, key=str)
    if unknown:
        raise ConfigError(f"{where}: inner_cv: unknown keys {unknown}; expected ['n_splits']")
    n = _as_python(value.get("n_splits", 5))
    if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= MAX_INNER_SPLITS:
        raise ConfigError(f"{where}: inner_cv: n_splits: expected an integer from 2 to {MAX_INNER_SPLITS}, "
                          f"got {n!r}")
    return {"n_splits": n}


def _validate_preprocessing(value, where):
    from ..preprocessing import Preprocessor

    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: preprocessing: expected a mapping, got {type(value).__name__}")
    defaults = {k: v for k, v in Preprocessor().get_params().items() if k in PREPROCESSING_KEYS}
    out = _check_ranges("preprocessing", _validate_params("preprocessing", value, defaults, where),
                        PREPROCESSING_RANGES, where, nullable=PREPROCESSING_NULLABLE)
    if "reference" in out and out["reference"] not in ("average", None):
        raise ConfigError(f"{where}: preprocessing: reference: expected 'average' or null, got {out['reference']!r}")
    return out


def _validate_steps(steps, where) -> list[dict]:
    if not isinstance(steps, list) or not steps:
        raise ConfigError(f"{where}: steps: expected a non-empty list of steps, got {steps!r}")
    out = []
    kind = "epochs"
    for i, step in enumerate(steps, 1):
        if isinstance(step, str):
            step = {"name": step}
        if not isinstance(step, Mapping) or "name" not in step:
            raise ConfigError(f"{where}: step {i}: expected a mapping with 'name' (and 'parameters'), got {step!r}")
        extra = sorted(set(step) - {"name", "parameters"}, key=str)
        if extra:
            raise ConfigError(f"{where}: step {i}: unknown keys {extra}; expected ['name', 'parameters']")
        name = step["name"]
        if not isinstance(name, str) or name not in STEPS:
            raise ConfigError(f"{where}: step {i}: expected one of {', '.join(STEPS)}, got {name!r}")
        spec = STEPS[name]
        if spec.takes != kind:
            source = "the pipeline's input" if i == 1 else f"step {i - 1}"
            raise ConfigError(
                f"{where}: step {i} {name}: expected input {_KIND_WORDS[spec.takes]}, got {_KIND_WORDS[kind]} "
                f"({source})"
            )
        params = _check_ranges(f"step {i} {name}", _validate_params(
            f"step {i} {name}", step.get("parameters") or {}, _step_defaults(name), where,
            PYRIEMANN_METRIC_KEYS.get(name, ())), STEP_RANGES.get(name, {}), where)
        out.append({"name": name, "parameters": params})
        kind = spec.gives
    if kind != "proba":
        raise ConfigError(f"{where}: steps: expected the last step to be a classifier, got {out[-1]['name']} "
                          f"(gives {_KIND_WORDS[kind]})")
    return out


def _step_defaults(name: str) -> dict:
    if name in CNN_STEPS:
        return _module_defaults(name)
    defaults = STEPS[name].factory()().get_params(deep=False)
    for key in _INJECTED:  # set from train(random_state=...), aux_ch_names and the model rate
        defaults.pop(key, None)
    return defaults


def _module_defaults(name: str) -> dict:
    from .cnn import module_class

    sig = inspect.signature(module_class(name))
    skip = {"n_chans", "n_outputs", "n_times", "sfreq", "chs_info", "input_window_seconds", "activation", "kwargs"}
    return {k: (None if p.default is inspect.Parameter.empty else p.default)
            for k, p in sig.parameters.items() if k not in skip}


def _cnn_training_defaults() -> dict:
    from .cnn import CNNClassifier

    params = CNNClassifier().get_params()
    for k in ("architecture", "module_params", "sfreq", "alignment", "random_state", "progress"):
        params.pop(k)
    return params


#: Allowed values of numeric settings: a test and its wording. None is refused for them unless named nullable:
#: the steps took it silently (Xdawn's nfilter: null kept every filter, a CNN's patience: null never stopped) or
#: failed with a raw TypeError (a filter order of null).
_AT_LEAST_1 = (lambda v: v >= 1, "at least 1")
#: (is_finite_number: math.isfinite raises OverflowError on an integer past float range, a YAML 1e400 written out)
_POSITIVE = (lambda v: is_finite_number(v) and v > 0, "a positive finite number")
_NON_NEGATIVE = (lambda v: is_finite_number(v) and v >= 0, "a number >= 0")
TRAINING_RANGES = {"max_epochs": _AT_LEAST_1, "patience": _AT_LEAST_1, "batch_size": _AT_LEAST_1, "lr": _POSITIVE,
                   "weight_decay": _NON_NEGATIVE, "valid_fraction": (lambda v: 0 < v < 1, "a fraction in (0, 1)"),
                   "valid_gap_s": _NON_NEGATIVE}
PREPROCESSING_RANGES = {"order": _AT_LEAST_1, "l_freq": _POSITIVE, "h_freq": _POSITIVE, "model_sfreq": _POSITIVE,
                        "baseline_s": _NON_NEGATIVE}
#: Preprocessing settings whose null means "none": no high-pass, no low-pass, no baseline correction.
PREPROCESSING_NULLABLE = ("l_freq", "h_freq", "baseline_s")
#: An order of 0 is an identity filter: the EMG would go without its high-pass or its envelope unsmoothed.
AUX_PREPROCESSING_RANGES = {"order": _AT_LEAST_1, "envelope_order": _AT_LEAST_1, "l_freq": _POSITIVE,
                            "envelope_hz": _POSITIVE}
#: Step parameters the step itself takes silently: pyRiemann slices ``nfilter`` filters, so -1 keeps all but one.
STEP_RANGES = {"XdawnCovariances": {"nfilter": _AT_LEAST_1}, "IntervalMeans": {"n_intervals": _AT_LEAST_1},
               "EEGEMGFeatures": {"eeg_intervals": _NON_NEGATIVE, "emg_intervals": _AT_LEAST_1, "emg_s": _POSITIVE},
               "StackedEEGEMG": {"eeg_intervals": _AT_LEAST_1, "emg_intervals": _AT_LEAST_1, "emg_s": _POSITIVE,
                                 "n_splits": (lambda v: 2 <= v <= MAX_INNER_SPLITS, f"from 2 to {MAX_INNER_SPLITS}"),
                                 "gap_s": _NON_NEGATIVE, "C": _POSITIVE}}


def _check_ranges(what: str, params: dict, ranges: dict, where: str, nullable: tuple = ()) -> dict:
    for key, value in params.items():
        if key in ranges and (key not in nullable if value is None else not ranges[key][0](value)):
            raise ConfigError(f"{where}: {what}: {key}: expected {ranges[key][1]}, got {shown(value)}")
    return params


def _as_python(value):
    """Numpy scalars and arrays (values a program read from an array) as the Python numbers and lists they hold:
    checked as those, and JSON-ready for the card."""
    return value.tolist() if isinstance(value, (np.generic, np.ndarray)) else value


def _validate_params(what: str, given, defaults: dict, where: str, metric_keys: tuple = ()) -> dict:
    if not isinstance(given, Mapping):
        raise ConfigError(f"{where}: {what}: expected a mapping of parameters, got {type(given).__name__}")
    unknown = sorted(set(given) - set(defaults), key=str)
    if unknown:
        raise ConfigError(f"{where}: {what}: unknown parameters {unknown}; expected a subset of {sorted(defaults)}")
    out = {}
    for key, value in given.items():
        default = defaults[key]
        value = _as_python(value)
        if value is None:  # "no value" (e.g. h_freq: null); estimators that need one say so themselves
            ok = True
        elif default is None and isinstance(value, bool):  # sklearn takes True as 1 (shrinkage: yes is 1.0)
            raise ConfigError(f"{where}: {what}: {key}: expected a number, a name or a list, got {value!r} (YAML reads "
                              f"yes, no, on and off as booleans)")
        elif isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        elif isinstance(default, str) and key == "metric":  # pyRiemann also takes {mean: ..., map: ...}
            ok = isinstance(value, str) or (isinstance(value, Mapping) and bool(metric_keys)
                                            and set(value) == set(metric_keys)
                                            and all(isinstance(v, str) for v in value.values()))
        elif isinstance(default, str):
            ok = isinstance(value, str)
        elif isinstance(default, (tuple, list)):
            ok = isinstance(value, (tuple, list))
        else:
            ok = True
        if not ok:
            like = (f"a metric name like the default {default!r}"
                    + (f" or a mapping of {' and '.join(metric_keys)} to names" if metric_keys else "")
                    if isinstance(default, str) and key == "metric"
                    else f"{type(default).__name__} like the default {default!r}")
            numeric = isinstance(default, int | float) and not isinstance(default, bool)
            raise ConfigError(f"{where}: {what}: {key}: expected {like}, got {value!r}"
                              + (_number_text_hint(value, integer=isinstance(default, int)) if numeric else ""))
        out[key] = list(value) if isinstance(value, tuple) else value
    return out


def _number_text_hint(value, integer: bool = False) -> str:
    """A hint for a number in exponent form that YAML read as text: PyYAML follows YAML 1.1, which reads one as a
    number only with digits, a dot and a signed exponent (``1e-3`` and ``1.0e3`` are strings, ``1.0e-3`` is a
    float). An empty string for other text, or one that YAML reads as a number (it was quoted)."""
    import yaml

    if not isinstance(value, str) or not re.fullmatch(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+", value.strip()):
        return ""
    if not isinstance(yaml.safe_load(value), str):
        return ""
    if integer:  # 1.0e+2 is a float, which a step's integer setting refuses in turn
        return " (YAML reads a number with an exponent as text or as a float: write the integer in digits)"
    return " (YAML reads a number with an exponent only with digits, a dot and a signed exponent, such as 1.0e-3)"


def _no_hint(value, integer: bool = False) -> str:
    """No hint: :func:`_number_text_hint` for a rule that was not read from YAML (a card's JSON, a Python caller)."""
    return ""


# -- construction ------------------------------------------------------------------------------------------------
def build_preprocessor(config: Mapping, sfreq: float, window_s: float, n_eeg: int | None = None):
    """The fitted preprocessor of a pipeline for raw windows at `sfreq` Hz whose classified part lasts
    `window_s` seconds: a :class:`~bci_brake.preprocessing.Preprocessor`, or for pipelines with
    ``aux_ch_names`` an :class:`~bci_brake.aux_preprocessing.InputPreprocessor` of `n_eeg` EEG rows and the aux
    rows."""
    from ..preprocessing import Preprocessor

    # the filters' own messages name a setting (l_freq), not which of the two sections holds it
    try:
        eeg = Preprocessor(sfreq=float(sfreq), window_s=float(window_s), **config["preprocessing"]).fit()
    except ConfigError as exc:
        raise ConfigError(f"{config['name']}: preprocessing: {exc}") from None
    if not config.get("aux_ch_names"):
        return eeg
    from ..aux_preprocessing import EMGEnvelope, InputPreprocessor

    try:
        aux = EMGEnvelope(sfreq=float(sfreq), window_s=float(window_s), model_sfreq=eeg.model_sfreq,
                          **config.get("aux_preprocessing", {})).fit()
    except ConfigError as exc:
        raise ConfigError(f"{config['name']}: aux_preprocessing: {exc}") from None
    return InputPreprocessor(eeg, aux, n_eeg=int(n_eeg or 0))


def build_estimator(config: Mapping, model_sfreq: float, random_state: int = 0, progress: bool = False,
                    gap_s: float = 1.0):
    """The unfitted estimator of a validated pipeline config; it takes preprocessed windows.

    Parameters
    ----------
    config : dict
        From :func:`load_pipeline_config`.
    model_sfreq : float
        Rate of the preprocessed windows in Hz (CNNs size their kernels with it).
    random_state : int
        Seed for every randomised step.
    progress : bool
        Show per-epoch progress bars (CNNs).
    gap_s : float
        Length of the raw windows (s): the least time between training and held-out windows of one subject in
        the estimator's own inner splits (Platt calibration's time blocks, a CNN's validation split), so that
        no two windows on different sides share a sample.

    Returns
    -------
    estimator : sklearn classifier
        ``fit(X (n, ch, n_out), y)`` and ``predict_proba``; a :class:`~sklearn.pipeline.Pipeline`, a
        :class:`~bci_brake.pipelines.riemann.RecenteredClassifier` (``recentering: unsupervised``), a
        :class:`~bci_brake.pipelines.cnn.CNNClassifier` (Euclidean alignment with ``recentering: unsupervised``),
        each optionally inside a
        :class:`~bci_brake.pipelines.calibration.PlattCalibratedClassifier` (``calibration: sigmoid``).
    """
    from sklearn.pipeline import Pipeline

    steps = config["steps"]
    if steps[0]["name"] in CNN_STEPS:
        from .cnn import CNNClassifier

        training = dict(config["training"])
        training["valid_gap_s"] = max(float(training.get("valid_gap_s", gap_s)), gap_s)
        return CNNClassifier(architecture=steps[0]["name"], module_params=dict(steps[0]["parameters"]),
                             sfreq=float(model_sfreq), random_state=random_state, progress=progress,
                             alignment="euclidean" if config["recentering"] == "unsupervised" else "none",
                             **training)
    built = []
    for step in steps:
        cls = STEPS[step["name"]].factory()
        params = dict(step["parameters"])
        known = cls().get_params()
        injected = {"random_state": random_state, "n_aux": len(config.get("aux_ch_names", [])),
                    "sfreq": float(model_sfreq),
                    "gap_s": max(float(params.get("gap_s", 0.0)), float(gap_s))}  # a longer gap may be asked for
        params.update({k: v for k, v in injected.items() if k in known})
        est = cls(**params)
        if hasattr(est, "_parameter_constraints"):  # sklearn's own constraint check, before any data are touched
            try:
                est._validate_params()
            except ValueError as exc:
                raise ConfigError(f"{config['name']}: step {step['name']}: {exc}") from None
        built.append((step["name"].lower(), est))
    if len(built) == 1 and steps[0]["name"] in AUX_STEPS:  # one classifier step: bare, so fit gets the groups
        estimator = built[0][1]
    elif config["recentering"] == "unsupervised":
        from .riemann import RecenteredClassifier

        split = next(i for i, s in enumerate(steps) if STEPS[s["name"]].gives == "spd") + 1
        estimator = RecenteredClassifier(covariances=Pipeline(built[:split]), classifier=Pipeline(built[split:]))
    else:
        estimator = Pipeline(built)
    if config["calibration"] == "sigmoid":
        from .calibration import PlattCalibratedClassifier

        estimator = PlattCalibratedClassifier(estimator, n_splits=config["inner_cv"]["n_splits"], gap_s=gap_s)
    return estimator
