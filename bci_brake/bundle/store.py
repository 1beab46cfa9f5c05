"""Bundles on disk: save, load with trust checks, and the registry of named, versioned bundles.

A bundle directory holds ``card.json`` and one weight file:

- ``model.skops`` for scikit-learn estimators (skops, never pickle; loading accepts only the types in
  :data:`TRUSTED_TYPES` beyond skops' own safe set);
- ``model.pt`` for CNNs: a torch ``state_dict`` loaded with ``torch.load(weights_only=True)`` into the network
  rebuilt from the card's pipeline configuration.

The card records each weight file's sha256 and :func:`load_model` refuses a file that does not match before
deserialising anything. The card is the root of trust: whoever can rewrite it can also rewrite the hashes, so
registries should be writable only by the people who train models.

Registry layout: ``REGISTRY/<name>/<version>/`` with integer versions (:func:`save_to_registry`,
:func:`resolve`, :func:`list_models`).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..atomic import OutputError, atomic_dir
from ..validation import (
    ModelError,
    ValidationError,
    check_count,
    check_path,
    check_positive,
    check_seed,
    describe_exception,
    is_ascii_integer,
    is_finite_number,
    shown,
)
from .card import CARD_FORMAT, NAME_PATTERN, ModelCard, check_model_name, scoring_needs
from .model import ModelBundle

CARD = "card.json"
SKOPS_FILE = "model.skops"
TORCH_FILE = "model.pt"
#: Types a ``model.skops`` may hold beyond those skops trusts by default (numpy arrays, sklearn estimators).
TRUSTED_TYPES = (
    "bci_brake.pipelines.calibration.PlattCalibratedClassifier",
    "bci_brake.pipelines.fusion.EEGEMGFeatures",
    "bci_brake.pipelines.fusion.StackedEEGEMG",
    "bci_brake.pipelines.lda.IntervalMeans",
    "bci_brake.pipelines.riemann.RecenteredClassifier",
    "pyriemann.classification.MDM",
    "pyriemann.estimation.XdawnCovariances",
    "pyriemann.spatialfilters.Xdawn",
    "pyriemann.tangentspace.TangentSpace",
)


def check_bundle_destination(path) -> Path:
    """Return `path` as a Path when a bundle may be saved there: new, an empty directory, or a bundle to replace
    (the directory is replaced as a whole, so a folder that is not a bundle is never clobbered)."""
    path = check_path(path)
    here = Path.cwd()
    if path.resolve() == here or path.resolve() in here.parents:  # replaced as a whole, the shell's folder too
        raise ValidationError(f"out: expected a folder outside the current directory, got {path} (which holds it); "
                              "name a new folder, e.g. models/mine")
    if path.exists() and not (path.is_dir() and (not any(path.iterdir()) or (path / CARD).is_file())):
        raise ValidationError(f"{path}: expected a new or empty directory or a model bundle to replace, got "
                              f"{'a non-empty directory' if path.is_dir() else 'a file'}")
    return path


def save_bundle(bundle: ModelBundle, path) -> ModelCard:
    """Write `bundle` to the directory `path` atomically (:meth:`.model.ModelBundle.save`).

    Returns
    -------
    card : ModelCard
        The card as written: ``files`` holds the weights' sha256, ``cnn`` a CNN's fitted metadata.
    """
    path = check_bundle_destination(path)
    if bundle.driver is not None:  # the weights would keep a re-centring reference, the card no driver statistics
        raise ValidationError(f"{bundle.key}: expected a bundle without a driver's score calibration, got one "
                              "calibrated to a driver; save it before calibrate(), and calibrate it again after "
                              "loading")
    # what scoring needs follows the estimator: set_reference gives a re-centred model the reference it lacked
    card = replace(bundle.card, recentering={**bundle.card.recentering,
                                             "scoring_needs": scoring_needs(bundle.needs_reference)})
    if _is_cnn(card):
        import torch

        state_dict, meta = bundle.estimator.fitted_state()
        buf = io.BytesIO()
        torch.save(state_dict, buf)
        blobs = {TORCH_FILE: buf.getvalue()}
        card = replace(card, cnn=meta)
    else:
        import skops.io as sio

        blobs = {SKOPS_FILE: sio.dumps(bundle.estimator)}
    card = replace(card, files={name: _sha256(data) for name, data in blobs.items()})
    with atomic_dir(path) as tmp:
        for name, data in blobs.items():
            (tmp / name).write_bytes(data)
        (tmp / CARD).write_text(json.dumps(card.to_dict(), indent=2, default=_json_default) + "\n", encoding="utf-8")
    return card


def build_card_preprocessor(card: ModelCard, where: str = CARD):
    """The fitted preprocessor a card describes: the EEG :class:`~bci_brake.preprocessing.Preprocessor`, inside
    an :class:`~bci_brake.aux_preprocessing.InputPreprocessor` with the aux block for models with aux channels.
    A card whose filter cannot be built, or makes other windows than its own rates and lengths, is refused
    (ModelError naming `where`, the card's path)."""
    from ..preprocessing import Preprocessor

    params = card.preprocessing.get("params")
    keys = sorted(Preprocessor().get_params())
    if not isinstance(params, dict) or (missing := [k for k in keys if k not in params]):
        got = f"a card without {', '.join(missing)}" if isinstance(params, dict) else type(params).__name__
        raise ModelError(f"{where}: preprocessing.params: expected the keys {', '.join(keys)}, got {got}")
    eeg = _built_filter(lambda: Preprocessor(**params).fit(), where, "preprocessing.params")
    # the card's own rates and lengths say what windows the model takes: the filter must make those
    if card.model_sfreq is not None:  # a NaN rate was blamed on the filter that makes another
        try:
            check_positive(card.model_sfreq, "model_sfreq")
        except ValidationError as exc:
            raise ModelError(f"{where}: {exc}") from None
    _check_made(eeg, ("sfreq", "window_s", "model_sfreq"), card, where, "preprocessing.params")
    if not card.aux_ch_names:
        return _check_window_length(eeg, card, where)
    from ..aux_preprocessing import EMGEnvelope, InputPreprocessor

    block = card.aux_preprocessing
    aux_params = None if block is None else block.get("params")
    if not isinstance(aux_params, dict):  # null or no params: a TypeError or KeyError that named no key
        key = "aux_preprocessing" if block is None else "aux_preprocessing.params"
        raise ModelError(f"{where}: {key}: expected the aux filter's settings (a model with aux channels "
                         f"{', '.join(card.aux_ch_names)}), got {shown(aux_params)}")
    aux = _built_filter(lambda: EMGEnvelope(**aux_params).fit(), where, "aux_preprocessing.params")
    # as the EEG filter's: another was refused as a decimation naming no key (the EEG and aux rates are one)
    _check_made(aux, ("sfreq", "window_s", "model_sfreq"), card, where, "aux_preprocessing.params")
    return _check_window_length(InputPreprocessor(eeg, aux, n_eeg=len(card.ch_names)), card, where)


def _check_made(fitted, keys, card: ModelCard, where: str, block: str) -> None:
    """Refuse a filter whose rates and lengths `keys` are not the card's own (they say what windows the model
    takes), naming `where` and the card's `block`."""
    for key in keys:
        value, want = getattr(fitted, "model_sfreq_" if key == "model_sfreq" else key), getattr(card, key)
        if want is not None and not np.isclose(value, want):
            raise ModelError(f"{where}: {block}: expected {key} {want:g} (the card's {key}), got a filter with "
                             f"{key} {value:g}")


def _check_window_length(preprocessor, card: ModelCard, where: str):
    """`preprocessor` when the card's raw windows hold what it reads (the classified part and the baseline
    before it); a ModelError naming `where` otherwise: a context_s edited below the baseline made every score
    refuse the caller's windows of the card's own length."""
    need = preprocessor.min_raw_samples()
    if card.n_times < need:
        raise ModelError(f"{where}: n_times: expected at least {need} samples (the preprocessing's window and "
                         f"baseline at {card.sfreq:g} Hz), got {card.n_times} (context_s {card.context_s:g} s + "
                         f"window_s {card.window_s:g} s)")
    return preprocessor


def _built_filter(build, where: str, key: str):
    """``build()``, a card's filter fitted; a ModelError naming `where` and `key` when it cannot be: the filter's
    own refusal (an order of 0 or given as text) or scipy's and Python's errors (a parameter it does not take)."""
    from ..validation import BciBrakeError

    try:
        return build()
    except BciBrakeError as exc:
        raise ModelError(f"{where}: {key}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{where}: {key}: expected a filter that can be built, got {exc}") from None


def _is_cnn(card: ModelCard) -> bool:
    from ..pipelines.config import CNN_STEPS

    steps = card.pipeline.get("steps")  # not validated here: only a CNN rebuilds its network from it (_load_cnn)
    return isinstance(steps, list) and bool(steps) and isinstance(steps[0], dict) and steps[0].get("name") in CNN_STEPS


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def read_card(path, identity: tuple[str, int] | None = None) -> ModelCard:
    """The card of a bundle directory, checked (:meth:`ModelCard.from_dict`) and listing its weight files.

    Parameters
    ----------
    path : path-like
    identity : (str, int), optional
        The name and version the bundle is addressed by: in a registry, its folders (:func:`registry_identity`),
        which the card then carries whatever it was saved with.

    Raises
    ------
    ModelError
        Missing directory or card, invalid JSON (also nested too deeply, or an integer of too many digits),
        missing keys or values of the wrong type, no weight files.
    """
    path = Path(path)
    if not path.is_dir():
        raise ModelError(f"{path}: expected a model bundle directory, got {'a file' if path.exists() else 'nothing'}")
    card_path = path / CARD
    try:
        has_card = card_path.is_file()
    except OSError as exc:  # a version folder that may not be searched (stat raises EACCES, not False)
        raise ModelError(f"{card_path}: expected a readable model card, got {exc.strerror or exc}") from None
    if not has_card:
        versions = held_versions(path)
        if versions:  # REGISTRY/<name>/ given where one of its versions was meant
            raise ModelError(f"{card_path}: expected a model card, got none: {path} is a model's folder of versions "
                             f"{', '.join(map(str, versions))}; pass one version's folder, such as "
                             f"{path / str(versions[-1])}")
        raise ModelError(f"{card_path}: expected a model card, got none (not a model bundle?)")
    try:
        d = json.loads(card_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{card_path}: expected valid JSON, got {exc}") from None
    except RecursionError:  # arrays or objects nested past the parser's stack: no card training writes
        raise ModelError(f"{card_path}: expected valid JSON, got arrays or objects nested too deeply to read "
                         "(corrupt card)") from None
    except ValueError:  # the one other refusal of json.loads: int() takes at most sys.get_int_max_str_digits()
        raise ModelError(f"{card_path}: expected numbers of at most {sys.get_int_max_str_digits()} digits, got an "
                         "integer of more (corrupt card)") from None
    except OSError as exc:  # unreadable (permissions, I/O): this bundle is refused, a listing goes on
        raise ModelError(f"{card_path}: expected a readable model card, got {exc.strerror or exc}") from None
    try:
        card = ModelCard.from_dict(d, name=str(card_path))
    except ModelError as exc:  # a card of another format is no damage: another bci-brake version wrote it
        other = isinstance(d, dict) and type(d.get("format")) is int and d["format"] != CARD_FORMAT
        raise ModelError(f"{exc} ({'written by another bci-brake version' if other else 'corrupt card'})") from None
    if not card.files:
        raise ModelError(f"{card_path}: files: expected weight file hashes, got {card.files!r}")
    _check_signals(card, card_path)
    return card if identity is None else replace(card, name=identity[0], version=int(identity[1]))


def _check_signals(card: ModelCard, where) -> None:
    """Refuse a card whose ``signals`` is not what its pipeline reads: a fused model's card saying ``eeg`` would
    be shown, listed and served as brain intention alone."""
    from ..pipelines.config import pipeline_signals

    try:
        expected = pipeline_signals(card.pipeline)
    except TypeError:  # a hand-edited aux_ch_names of null or a number
        raise ModelError(f"{where}: pipeline: expected aux_ch_names as a list of channel names, got "
                         f"{shown(card.pipeline.get('aux_ch_names'))}") from None
    if card.signals != expected:
        raise ModelError(f"{where}: signals: expected {expected!r} (what pipeline {card.pipeline['name']} reads), "
                         f"got {shown(card.signals)}")


def registry_identity(path) -> tuple[str, int]:
    """``(name, version)`` of a registry bundle directory ``REGISTRY/<name>/<version>``."""
    path = Path(path)
    return path.parent.name, int(path.name)


def _read_verified(path: Path, card: ModelCard) -> dict[str, bytes]:
    blobs = {}
    for name, expected in card.files.items():
        if name not in (SKOPS_FILE, TORCH_FILE):
            raise ModelError(f"{path / CARD}: files: expected {SKOPS_FILE} or {TORCH_FILE}, got {name!r}")
        file = path / name
        if not file.is_file():
            raise ModelError(f"{file}: expected the weight file listed in the card, got none")
        data = file.read_bytes()
        got = _sha256(data)
        if got != expected:
            raise ModelError(
                f"{name}: sha256 mismatch, expected {expected}, got {got} — the file was modified after training"
            )
        blobs[name] = data
    return blobs


def _check_weight_files(path: Path, card: ModelCard) -> None:
    """Refuse a card whose weight file is not its pipeline's kind (a CNN's torch weights, else a skops archive),
    before either is deserialised."""
    expected = TORCH_FILE if _is_cnn(card) else SKOPS_FILE
    if list(card.files) != [expected]:
        kind = "a CNN" if expected == TORCH_FILE else "a scikit-learn"
        raise ModelError(f"{path / CARD}: files: expected {expected} ({kind} pipeline, {card.pipeline['name']}), "
                         f"got {', '.join(map(repr, card.files))}")


def _input_rows(estimator) -> int | None:
    """Rows (channels, then aux channels) per window that a fitted estimator takes, where its kind records them:
    ``n_features_in_`` (scikit-learn's count for 3-D input: IntervalMeans, the re-centring and Platt wrappers,
    CNNs), ``n_channels_`` (EEGEMGFeatures), Xdawn's filters (n_filters, n_channels), a pipeline's first step, a
    fusion's feature step; None elsewhere."""
    from sklearn.pipeline import Pipeline

    if isinstance(estimator, Pipeline):
        return _input_rows(estimator.steps[0][1]) if estimator.steps else None
    for attr in ("n_features_in_", "n_channels_"):
        n = getattr(estimator, attr, None)
        if isinstance(n, (int, np.integer)) and not isinstance(n, bool):
            return int(n)
    filters = getattr(getattr(estimator, "Xd_", None), "filters_", None)
    if isinstance(filters, np.ndarray) and filters.ndim == 2:
        return filters.shape[1]
    features = getattr(estimator, "features_", None)
    return None if features is None else _input_rows(features)


def _aux_rows(estimator) -> int | None:
    """Aux rows (after the EEG rows) per window that a fitted estimator reads as aux, where it records them:
    ``n_aux`` of the fusion steps (EEGEMGFeatures, StackedEEGEMG), a pipeline's first step, the Platt wrapper's
    fitted estimator; None elsewhere."""
    from sklearn.pipeline import Pipeline

    if isinstance(estimator, Pipeline):
        return _aux_rows(estimator.steps[0][1]) if estimator.steps else None
    n = getattr(estimator, "n_aux", None)
    if isinstance(n, (int, np.integer)) and not isinstance(n, bool):
        return int(n)
    inner = getattr(estimator, "estimator_", None)
    return None if inner is None else _aux_rows(inner)


def _check_estimator(estimator, card: ModelCard, weights: str) -> None:
    """Refuse weights that cannot score the card's windows: not a fitted binary classifier, one fitted on
    another number of rows than the card's input channels (it would fail at the first score instead), or one
    that reads another number of those rows as aux channels than the card's (the EMG would be filtered as EEG,
    or EEG as EMG, and scored without a word)."""
    if not callable(getattr(estimator, "predict_proba", None)) or np.size(getattr(estimator, "classes_", None)) != 2:
        raise ModelError(f"{weights}: expected a fitted binary classifier (predict_proba and two classes_), got "
                         f"{type(estimator).__name__}")
    rows, expected = _input_rows(estimator), len(card.input_ch_names)
    if rows is not None and rows != expected:
        raise ModelError(f"{weights}: expected an estimator fitted on {expected} channels (the card's "
                         f"input_ch_names), got one fitted on {rows}")
    aux, expected = _aux_rows(estimator), len(card.aux_ch_names)
    if aux is not None and aux != expected:
        raise ModelError(f"{weights}: expected an estimator reading {expected} aux channels (the card's "
                         f"aux_ch_names), got one reading {aux}")


def _load_skops(data: bytes):
    import skops.io as sio

    try:
        untrusted = sio.get_untrusted_types(data=data)
    except Exception as exc:  # skops raises several types for malformed archives
        raise _unreadable_skops(exc) from None
    refused = sorted(set(untrusted) - set(TRUSTED_TYPES))
    if refused:
        raise ModelError(f"{SKOPS_FILE}: expected only trusted types, got {', '.join(refused)}; refusing to load")
    try:
        return sio.loads(data, trusted=untrusted)
    except Exception as exc:  # a readable schema over damaged members: numpy's ValueError, zipfile's KeyError, ...
        raise _unreadable_skops(exc) from None


def _unreadable_skops(exc: Exception) -> ModelError:
    return ModelError(f"{SKOPS_FILE}: expected a skops archive, got an unreadable file ({describe_exception(exc)})")


def _load_cnn(data: bytes, card: ModelCard, n_out: int):
    import torch

    from ..pipelines.cnn import CNNClassifier
    from ..pipelines.config import build_estimator, load_pipeline_config

    config = load_pipeline_config(card.pipeline)
    # as train wrote it: int() raised a bare ValueError on text and took 1.5 as 1
    seed = check_seed(card.training.get("random_state", 0), "training.random_state")
    check_positive(card.model_sfreq, "model_sfreq")  # the network's rate: None raised float()'s TypeError
    params = build_estimator(config, card.model_sfreq, random_state=seed,
                             gap_s=card.context_s + card.window_s).get_params()
    try:
        state = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
        meta = card.cnn or {}
        # the input scale multiplies every window (NaN or inf gave NaN p, 0 one p for all); 0 channels raised
        # ZeroDivisionError in the network's build
        scale = check_positive(meta.get("scale"), "cnn.scale")
        lo, hi = float(np.finfo(np.float32).tiny), float(np.finfo(np.float32).max)  # compared as float64
        if not lo <= scale <= hi:  # scoring casts it to float32: inf gave NaN p, 0 one p for all
            raise ValidationError(f"cnn.scale: expected a positive number within float32 range ({lo:.3g} to "
                                  f"{hi:.3g}), got {shown(meta['scale'])}")
        n_chans = check_count(meta.get("n_chans"), "cnn.n_chans")
        n_times = check_count(meta.get("n_times"), "cnn.n_times")  # int() took 1.5 as 1, named no key for text
        if n_times != n_out:  # another length failed in braindecode's or torch's words, or at the first score
            raise ValidationError(f"cnn.n_times: expected {n_out} (the samples of a preprocessed window, window_s × "
                                  f"model_sfreq), got {n_times}")
        check_count(meta.get("best_epoch"), "cnn.best_epoch", minimum=0)
        if "reference" in meta:  # Euclidean alignment's: another shape failed every score, NaN gave NaN p
            try:
                reference = np.asarray(meta["reference"])
            except ValueError:  # ragged rows
                reference = np.empty(0)
            if (reference.dtype.kind not in "iuf" or reference.shape != (n_chans, n_chans)
                    or not np.isfinite(reference).all()):
                raise ValidationError(f"cnn.reference: expected a {n_chans} × {n_chans} matrix of finite numbers "
                                      f"(cnn.n_chans rows), got {shown(meta['reference'])}")
            _check_reference(reference)
        # the binary check after loading refused other class counts without naming the key
        classes = meta.get("classes")
        if not (isinstance(classes, list) and len(classes) == 2 and classes[0] != classes[1]
                and all(is_finite_number(c) or isinstance(c, (str, bool)) for c in classes)):
            raise ValidationError(f"cnn.classes: expected two distinct class labels, got {shown(classes)}")
        # metadata only, but list() raised a TypeError naming no key for null or a number, and took text as letters
        for key, what, item_ok in (("class_weight", "a list of numbers", is_finite_number),
                                   ("history", "a list of epochs (objects)", lambda e: isinstance(e, dict))):
            value = meta.get(key)
            if not (isinstance(value, list) and all(map(item_ok, value))):
                raise ValidationError(f"cnn.{key}: expected {what}, got {shown(value)}")
        try:
            return CNNClassifier.from_fitted(params, meta, state)
        except RuntimeError:  # torch's size mismatch named the network's tensors, not the card's key
            if n_chans != len(card.input_ch_names):
                raise ValidationError(f"cnn.n_chans: expected {len(card.input_ch_names)} (the card's "
                                      f"input_ch_names), got {n_chans}") from None
            raise
    except ValidationError:
        raise
    except (pickle.UnpicklingError, RuntimeError, KeyError, ValueError, EOFError) as exc:
        # one line: torch lists every mismatched tensor on a line of its own
        raise ModelError(f"{TORCH_FILE}: expected weights of the card's network, got "
                         f"{describe_exception(exc)}") from None


def _check_reference(reference: np.ndarray) -> None:
    """Refuse a Euclidean alignment reference, shape (n_chans, n_chans), V², that is no mean spatial covariance:
    the alignment reads its lower triangle and whitens by its eigenvalues above a fraction of the largest, so
    one of zeros (or negative definite) aligned every window to zeros, one p for all, and an asymmetric one was
    read as another matrix."""
    from ..pipelines.cnn import ALIGNMENT_RANK_TOL

    largest = np.abs(reference).max()
    tol = ALIGNMENT_RANK_TOL * largest  # rounding, and the average reference's null direction, lie below it
    if not largest > 0:
        got = "a matrix of zeros"
    elif np.abs(reference - reference.T).max() > tol:
        got = "an asymmetric matrix"
    elif (w := np.linalg.eigvalsh(reference))[0] < -tol:
        got = f"one with eigenvalue {w[0]:.3g} (largest {w[-1]:.3g})"
    else:
        return
    raise ValidationError(f"cnn.reference: expected a mean spatial covariance (symmetric, positive semi-definite, "
                          f"not 0), got {got}")


def load_model(path, identity: tuple[str, int] | None = None) -> ModelBundle:
    """Load a bundle directory written by :meth:`ModelBundle.save`.

    Each weight file's sha256 is checked against the card before anything is deserialised; skops archives may
    hold only :data:`TRUSTED_TYPES` beyond skops' safe defaults; torch weights are loaded with
    ``weights_only=True``. The weights must be of the card's kind (torch for a CNN pipeline, skops otherwise)
    and hold a binary classifier fitted on the card's input channels, reading its aux channels as aux. `identity`
    as for :func:`read_card` (see :func:`load_registered`).

    Raises
    ------
    ModelError
        Missing or corrupt card, missing or modified weight file, untrusted types, weights of the other kind, or
        weights that do not fit (another network, no binary classifier, another number of channels or of aux
        channels).
    """
    from ..validation import BciBrakeError
    from ..windows import WindowSpec

    path = check_path(path)
    card = read_card(path, identity)
    blobs = _read_verified(path, card)
    _check_weight_files(path, card)
    try:
        preprocessor = build_card_preprocessor(card, where=str(path / CARD))  # first: a CNN's n_times is its n_out_
        estimator = (_load_cnn(blobs[TORCH_FILE], card, preprocessor.n_out_) if TORCH_FILE in blobs
                     else _load_skops(blobs[SKOPS_FILE]))
        _check_estimator(estimator, card, next(iter(blobs)))
        spec = WindowSpec.from_dict(card.window_spec)
        return ModelBundle(preprocessor, estimator, spec, card)
    except ModelError:
        raise
    except (BciBrakeError, KeyError, TypeError) as exc:
        raise ModelError(f"{path / CARD}: expected a complete, valid card, got {type(exc).__name__}: {exc}") from None


# -- registry ----------------------------------------------------------------------------------------------------
def _version_dirs(registry: Path, name: str) -> list[int]:
    folder = Path(registry) / check_model_name(name)
    if not folder.is_dir():
        return []
    return sorted(int(p.name) for p in folder.iterdir() if p.is_dir() and _is_version(p.name))


def registry_versions(registry, name: str) -> list[int]:
    """Versions of model `name` in `registry` that hold a card, ascending; a version folder that may not be
    searched is one too, so reading its card names that version instead of hiding the model's other versions."""
    return [v for v in _version_dirs(Path(registry), name) if _may_hold_card(Path(registry) / name / str(v))]


def held_versions(folder) -> list[int]:
    """The versions of `folder` when it is a registry model's folder (``REGISTRY/<name>/``; ``.`` and ``..``
    taken as the folders they name), else []."""
    folder = Path(os.path.abspath(folder))
    if not NAME_PATTERN.match(folder.name):
        return []
    try:
        return registry_versions(folder.parent, folder.name)
    except OSError:  # a folder that may not be listed
        return []


def _may_hold_card(folder: Path) -> bool:
    try:
        return (folder / CARD).is_file()
    except OSError:  # EACCES from stat: read_card refuses this version alone, in one line
        return True


def next_version(registry, name: str) -> int:
    """One more than the highest version of `name` (1 for a new name).

    Raises
    ------
    ModelError
        That version has more than :data:`MAX_VERSION_DIGITS` digits (a version folder made by hand):
        listings and references would not see it.
    """
    versions = _version_dirs(Path(registry), name)
    return _listable(name, versions[-1] + 1 if versions else 1)


def _listable(name: str, version: int) -> int:
    """`version`, else :class:`ModelError` where it has more digits than :func:`_is_version` lists."""
    if len(str(version)) > MAX_VERSION_DIGITS:
        raise ModelError(f"model {name}: expected a next version of at most {MAX_VERSION_DIGITS} digits, got "
                         f"{version} (after a version made by hand; longer versions are not listed)")
    return version


#: Most digits of a version (a registry counts up from 1, so 18 digits is never reached): ``int`` raises
#: ValueError for strings of over 4300 digits, so a longer one is refused before it is converted.
MAX_VERSION_DIGITS = 18


def _is_version(text: str, folder: bool = True) -> bool:
    """A positive integer in at most :data:`MAX_VERSION_DIGITS` ASCII digits ("²" is a digit to ``str.isdigit``
    but no number to ``int``); as a `folder` name written the one way versions are saved ("03" would list
    version 3 twice beside "3")."""
    ok = is_ascii_integer(text, MAX_VERSION_DIGITS) and int(text) > 0
    return ok and (not folder or text == str(int(text)))


def parse_ref(ref: str) -> tuple[str, int | None]:
    """Split ``"name"`` or ``"name@version"``; raise ValidationError for bad names or versions."""
    if not isinstance(ref, str):
        raise ValidationError(f"model: expected 'name' or 'name@version', got {shown(ref)}")
    name, sep, version = ref.partition("@")
    check_model_name(name)
    if not sep:
        return name, None
    if not _is_version(version, folder=False):
        raise ValidationError(f"model version: expected a positive integer of at most {MAX_VERSION_DIGITS} digits, "
                              f"got {shown(version)}")
    return name, int(version)


def resolve(registry, ref: str) -> Path:
    """Bundle directory of ``"name"`` (highest version) or ``"name@version"`` in `registry`.

    Raises
    ------
    ModelError
        Unknown name or version (the message lists what exists), or a `registry` that is no folder.
    """
    registry = Path(registry)
    name, version = parse_ref(ref)
    versions = registry_versions(registry, name)
    if not versions and not registry.is_dir():  # a mistyped --registry, not an unknown model of an empty one
        raise ModelError(f"registry: expected a directory of <name>/<version>/ bundles, got "
                         f"{'a file' if registry.exists() else 'no such folder'} {registry}")
    if not versions:
        known = ", ".join(sorted({m["name"] for m in list_models(registry)})) or "none"
        raise ModelError(f"model {name!r}: expected one of the registry's models ({known}), got an unknown name")
    if version is None:
        version = versions[-1]
    elif version not in versions:
        raise ModelError(f"model {name}@{version}: expected one of versions {', '.join(map(str, versions))}, "
                         f"got {version}")
    return registry / name / str(version)


def load_registered(registry, ref: str) -> ModelBundle:
    """The bundle ``"name"`` (highest version) or ``"name@version"`` of `registry`, named by its folders: a
    bundle saved as ``REGISTRY/riemann/2`` is ``riemann@2`` wherever it is addressed by name (listings, live
    sessions, the server); a bundle directory given as a path is named by its card."""
    path = resolve(registry, ref)
    return load_model(path, registry_identity(path))


def list_models(registry, on_error=None) -> list[dict]:
    """Card summaries of every bundle in `registry` (name, then version order).

    Parameters
    ----------
    registry : path-like
        A missing folder holds no models.
    on_error : callable, optional
        ``on_error(message)`` for each version whose card cannot be read (skipped either way).
    """
    registry = Path(registry)
    out = []
    if not registry.is_dir():
        return out
    for folder in sorted(p for p in registry.iterdir() if p.is_dir() and NAME_PATTERN.match(p.name)):
        try:
            versions = registry_versions(registry, folder.name)
        except OSError as exc:  # an unreadable model folder: skipped as a corrupt version is
            if on_error is not None:
                on_error(f"{folder}: expected a readable model folder, got {exc.strerror or exc}")
            continue
        for version in versions:
            path = folder / str(version)
            try:
                out.append(read_card(path, (folder.name, version)).summary(path))
            except ModelError as exc:
                if on_error is not None:
                    on_error(str(exc))
    return out


def save_to_registry(bundle: ModelBundle, registry, name: str | None = None) -> Path:
    """Save `bundle` as the next version of `name` (default: its own name) in `registry`.

    The version directory is reserved with an exclusive ``mkdir`` first, so two trainings saving the same name at
    once get different versions.

    Parameters
    ----------
    bundle : ModelBundle
    registry : path-like
    name : str, optional
        A model name (:func:`.card.check_model_name`); None saves under the bundle's own name.

    Returns
    -------
    path : Path
        ``registry/name/version``.

    Raises
    ------
    OutputError
        `registry` cannot be written.
    ModelError
        The next version would have more digits than a version may have (:func:`next_version`).
    """
    registry = Path(registry)
    name = check_model_name(bundle.name if name is None else name)  # "" is a name refused, as --name "" is
    try:
        # where a link points, as simulate writes its dataset: a link to a folder not made yet is EEXIST to mkdir
        Path(os.path.realpath(registry / name)).mkdir(parents=True, exist_ok=True)
        version = next_version(registry, name)
        while True:
            try:
                os.mkdir(registry / name / str(version))
                break
            except FileExistsError:  # another save took it, or a file (no bundle) holds the name: try the next
                version = _listable(name, max(version + 1, next_version(registry, name)))
    except OSError as exc:  # a file where a folder goes, a read-only disk
        raise OutputError(f"registry: expected a writable directory, got {exc.strerror or exc} on "
                          f"{exc.filename or registry}") from None
    card = bundle.card
    bundle.name, bundle.version = name, version
    try:
        return bundle.save(registry / name / str(version))
    except BaseException:
        bundle.card = card  # a refused save leaves the bundle as it was, not named for a version never written
        (registry / name / str(version)).rmdir()  # release the reservation; save left nothing inside
        raise
