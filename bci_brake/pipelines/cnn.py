"""braindecode CNNs (EEGNet, EEGInceptionERP) as a scikit-learn classifier, trained by a plain torch loop.

Training choices, all recorded in the model card:

- input scaling: every window is multiplied by ``scale_ = 1 / std`` of the training input (one number for all
  channels, so the topography the networks learn from is kept; volts become unit-variance values);
- class imbalance: cross-entropy weighted ``n / (2 n_c)`` per class (one emergency every ~30 s against
  continuous driving), so the softmax estimates the posterior under equal class priors like the other pipelines;
- early stopping on ``valid_loss`` of an inner validation split that holds out whole subjects (at least three
  subjects) or each subject's last windows in time with a gap (see
  :func:`~bci_brake.pipelines.splits.holdout_split`); the best epoch's weights are kept;
- reproducibility: ``torch.manual_seed(random_state)`` before the network is built, and a fixed number of torch
  threads during fit (restored afterwards), so a run is the same on the same machine and device.

The loop is the math of braindecode's ``EEGClassifier`` (skorch) with the settings this project used: the same
initialisation, one shuffled permutation per epoch drawn from torch's global generator as skorch's
``RandomSampler`` draws it, full batches only (braindecode's ``iterator_train__drop_last``), AdamW,
class-weighted cross-entropy, ``valid_loss`` as skorch averages it (the mean of per-batch losses weighted by
batch size) and skorch's ``EarlyStopping`` rule (an improvement is a loss below ``(1 - 1e-4)`` times the best;
stop after `patience` epochs without one). What it leaves out is what is not the
network's own work: skorch's per-sample dataset indexing and collation of every batch, a ``valid_acc`` scoring
callback, and validation through a second ``DataLoader`` in batches of `batch_size` (here one pass under
:func:`torch.inference_mode`, the per-batch averaging done on the per-window losses).

**EEGNet spatial filter first.** An EEGNet of braindecode's stock layout is trained and scored through
:class:`~bci_brake.pipelines.eegnet_spatial_first.SpatialFirstEEGNet`: the same function of the same parameters
(its batch-norm statistics as quadratic forms of the temporal kernels), without the ``F1 × n_chans`` temporal
maps that make four fifths of a stock training step; the weights saved are the braindecode network's.

**Threads.** Training runs ``n_threads`` torch threads, by default
:func:`~bci_brake.threads.training_threads` (half the cores, at most 2; ``BCI_BRAKE_TORCH_THREADS`` overrides it),
capped by torch's current setting so a parallel fold keeps its budget. These networks are small: on cores shared
with other processes the spinning OpenMP threads wait for each other (on a 2-core machine under load, one EEGNet
training step took 0.21 s with one thread and 1.3 s with two), and on an idle one a second thread gave the stock
EEGNet 1.4× and the spatial-first one nothing.
Parallel folds (:func:`~bci_brake.parallel.run_tasks`) use the cores instead. Scoring follows the shared
policy, :func:`~bci_brake.threads.torch_threads` (``n_threads`` or the scoring default, capped by torch's
current setting, so a server worker keeps its one thread).

**Euclidean alignment** (``alignment="euclidean"``, a pipeline's ``recentering: unsupervised``; He & Wu 2020,
IEEE TBME 67:399): before the network, every subject's windows are whitened by the inverse square root of that
subject's mean spatial covariance ``R = mean_i X_i X_iᵀ / n_times``, so that each driver's data reach the network
with the identity as mean covariance whatever the head, cap and amplitudes. Training aligns each training subject
with its own windows (``groups``); scoring a new driver needs that driver's unlabelled windows
(:meth:`CNNClassifier.set_reference`, which :meth:`~bci_brake.bundle.ModelBundle.calibrate` calls with the first
seconds of a drive) or ``groups``. The average reference leaves ``R`` one rank short; its null direction is left
out (pseudo-inverse square root), not amplified.

**Devices.** ``device="auto"`` trains on CUDA when ``torch.cuda.is_available()``, else on the CPU; ``"cuda"``
without CUDA is a :class:`~bci_brake.validation.ConfigError`. The device used is ``device_`` and the card's
``cnn.device``. Weights are saved from the CPU as a ``state_dict`` (no pickled objects) and restored with
``torch.load(weights_only=True)`` into a network rebuilt from the card's configuration
(:meth:`CNNClassifier.from_fitted`), on the CPU unless another device is asked for. On CUDA, cuDNN picks its
own convolution algorithms, so scores differ from the CPU's in float32 rounding only; the documented tolerance
is :data:`DEVICE_ATOL` on probabilities.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.validation import check_is_fitted

from ..threads import torch_threads, training_threads
from ..validation import ConfigError, ModelError, TooFewTargetsError, check_window_stack, is_ascii_integer

ARCHITECTURES = ("EEGNet", "EEGInceptionERP")
#: Devices a CNN accepts (``cuda:N`` names one GPU).
DEVICES = ("auto", "cpu", "cuda")
#: Largest absolute difference allowed between CPU and CUDA probabilities of the same weights and windows
#: (float32 arithmetic in other orders and cuDNN's convolution algorithms); tests/pipelines/test_pipelines.py checks it
#: where CUDA is available.
DEVICE_ATOL = 1e-4
#: skorch ``EarlyStopping``'s default relative threshold: an epoch improves when its loss is below
#: ``(1 - EARLY_STOPPING_REL) * best``.
EARLY_STOPPING_REL = 1e-4
#: Windows per forward pass when computing the validation loss (no gradients, so any size gives the same sums).
VALID_BATCH = 1024
#: Input alignments of :class:`CNNClassifier` (``euclidean``: He & Wu 2020).
ALIGNMENTS = ("none", "euclidean")
#: Eigenvalues of a reference covariance below this fraction of its largest are its null space (the average
#: reference's constant vector): left out of the alignment rather than amplified.
ALIGNMENT_RANK_TOL = 1e-10


def mean_spatial_covariance(X: np.ndarray) -> np.ndarray:
    """Euclidean alignment's reference: the mean of ``X_i X_iᵀ / n_times`` over windows.

    Parameters
    ----------
    X : ndarray, shape (n_windows, n_channels, n_times)
        Preprocessed windows, volts.

    Returns
    -------
    R : ndarray, shape (n_channels, n_channels), float64, V²
    """
    X = np.asarray(X)
    if X.ndim != 3 or X.shape[0] == 0:
        raise ValueError(f"X: expected windows of shape (n_windows, n_channels, n_times), got {X.shape}")
    R = np.zeros((X.shape[1], X.shape[1]))
    for lo in range(0, X.shape[0], 1024):  # float64 sums over bounded float32 chunks
        chunk = np.asarray(X[lo:lo + 1024], dtype=np.float64)
        R += np.einsum("nct,ndt->cd", chunk, chunk)
    return R / (X.shape[0] * X.shape[2])


def alignment_matrix(R: np.ndarray) -> np.ndarray:
    """``R^(-1/2)`` on the range of `R` (pseudo-inverse square root), shape (n_channels, n_channels), float32."""
    w, V = np.linalg.eigh(R)
    keep = w > w[-1] * ALIGNMENT_RANK_TOL
    inv_sqrt = np.zeros_like(w)
    inv_sqrt[keep] = 1.0 / np.sqrt(w[keep])
    return ((V * inv_sqrt) @ V.T).astype(np.float32)


def module_class(architecture: str):
    """The braindecode model class of `architecture`."""
    if architecture not in ARCHITECTURES:
        raise ValueError(f"architecture: expected one of {', '.join(ARCHITECTURES)}, got {architecture!r}")
    with warnings.catch_warnings():  # braindecode's import emits MNE montage deprecation warnings
        warnings.simplefilter("ignore")
        import braindecode.models as models
    return getattr(models, architecture)


def resolve_device(device: str) -> str:
    """The torch device of `device`: ``"auto"`` is ``"cuda"`` when CUDA is available, else ``"cpu"``.

    Raises
    ------
    ConfigError
        For a name other than auto, cpu, cuda or cuda:N, or CUDA asked for where torch sees none.
    """
    import torch

    text = check_device_name(device)
    base, _, index = text.partition(":")
    if base == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if base == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device: expected auto or cpu on this machine, got {device!r}: torch "
                              f"{torch.__version__} sees no CUDA device")
        if index and int(index) >= torch.cuda.device_count():
            raise ConfigError(f"device: expected cuda:0 to cuda:{torch.cuda.device_count() - 1}, got {device!r}")
    return text


def check_device_name(device) -> str:
    """`device` as a lower-case name (auto, cpu, cuda or cuda:N), whatever this machine has.

    Raises
    ------
    ConfigError
        For any other name.
    """
    text = str(device).strip().lower()
    base, colon, index = text.partition(":")
    # a bare "cpu:" or "cuda:" passes for a name but is no torch device: refused here, not after the reading
    if base not in DEVICES or (colon and (base != "cuda" or not is_ascii_integer(index))):
        raise ConfigError(f"device: expected one of {', '.join(DEVICES)} (or cuda:N), got {device!r}")
    return text


def with_device(config: dict, device: str | None) -> dict:
    """`config` (a validated pipeline configuration) training on `device` when it is a CNN pipeline; other
    pipelines and ``device=None`` leave it as it is. The device name is checked here, before any data is read.

    Raises
    ------
    ConfigError
        For an unknown device or CUDA where torch sees none (see :func:`resolve_device`).
    """
    from .config import CNN_STEPS

    if device is None:
        return config
    resolve_device(device)
    if config["steps"][0]["name"] not in CNN_STEPS:
        return config
    return {**config, "training": {**config["training"], "device": str(device).strip().lower()}}


def with_resolved_device(config: dict) -> dict:
    """`config` (a validated pipeline configuration) with a CNN's device named as the one it trains on here
    (``"auto"`` becomes ``"cpu"`` or ``"cuda"``); other pipelines as they are. Evaluation keys the folds it runs
    on this machine on this, so folds computed on the CPU are not reused on a CUDA machine, nor the reverse."""
    from .config import CNN_STEPS

    if config["steps"][0]["name"] not in CNN_STEPS:
        return config
    device = config["training"].get("device", CNNClassifier().device)
    return {**config, "training": {**config["training"], "device": resolve_device(device)}}


def _draw_seed() -> int:
    """One int64 from torch's global generator, as each DataLoader iterator and RandomSampler draws it."""
    import torch

    return int(torch.empty((), dtype=torch.int64).random_().item())


class CNNClassifier(ClassifierMixin, BaseEstimator):
    """A braindecode CNN trained with class-weighted cross-entropy, AdamW and early stopping.

    Parameters
    ----------
    architecture : {"EEGNet", "EEGInceptionERP"}
    module_params : dict, optional
        Keyword arguments of the braindecode model besides ``n_chans``, ``n_outputs``, ``n_times``, ``sfreq``.
    sfreq : float
        Rate of the input windows in Hz (kernel lengths in seconds depend on it).
    max_epochs : int
        Upper bound on epochs; early stopping usually ends sooner.
    patience : int
        Epochs without a lower validation loss before stopping.
    batch_size : int
    lr : float
        AdamW learning rate.
    weight_decay : float
        AdamW weight decay.
    valid_fraction : float
        Share of subjects (or of each subject's latest windows) held out for early stopping.
    valid_gap_s : float
        Training windows closer than this (s) to a validation window of the same subject are dropped; at least
        the raw window length (1 s by default) so no sample is on both sides.
    n_threads : int, optional
        Torch threads: during fit (default :func:`~bci_brake.threads.training_threads`, see the module notes)
        and predict (default: the shared scoring policy, :func:`~bci_brake.threads.torch_threads`).
    device : {"auto", "cpu", "cuda"} or "cuda:N"
        Where to train and score; ``auto`` is CUDA when available.
    alignment : {"none", "euclidean"}
        Euclidean alignment of each subject's windows before the network (see the module notes).
    random_state : int or None
        Seed of the validation split and the weights (None: a fresh one per fit).
    progress : bool
        Show a progress bar with one step per epoch.

    Attributes
    ----------
    module_ : torch.nn.Module
        The trained network (eval mode, on ``device_``), best validation epoch.
    device_ : str
        The torch device of ``module_`` (``"cpu"``, ``"cuda"``, ...).
    scale_ : float
        Input multiplier, 1 / std of the training windows (1/V).
    classes_ : ndarray, shape (2,)
    n_features_in_ : int
        Channels.
    n_times_ : int
        Samples per window.
    class_weight_ : list of float
        Cross-entropy weights of classes 0 and 1.
    history_ : list of dict
        ``epoch``, ``train_loss``, ``valid_loss`` per epoch.
    best_epoch_ : int
        Epoch whose weights were kept (1-based): the last one that improved the validation loss.
    reference_ : ndarray, shape (n_channels, n_channels)
        With ``alignment="euclidean"``: the mean spatial covariance windows scored without `groups` are aligned
        with: the training data's own when they came from one subject, else set by :meth:`set_reference`.
    """

    def __init__(
        self,
        architecture: str = "EEGNet",
        module_params: dict | None = None,
        sfreq: float = 100.0,
        max_epochs: int = 30,
        patience: int = 5,
        batch_size: int = 64,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        valid_fraction: float = 0.2,
        valid_gap_s: float = 1.0,
        n_threads: int | None = None,
        device: str = "auto",
        alignment: str = "none",
        random_state: int = 0,
        progress: bool = False,
    ):
        self.architecture = architecture
        self.module_params = module_params
        self.sfreq = sfreq
        self.max_epochs = max_epochs
        self.patience = patience
        self.batch_size = batch_size
        self.lr = lr
        self.weight_decay = weight_decay
        self.valid_fraction = valid_fraction
        self.valid_gap_s = valid_gap_s
        self.n_threads = n_threads
        self.device = device
        self.alignment = alignment
        self.random_state = random_state
        self.progress = progress

    def _build_module(self, n_chans: int, n_times: int):
        params = {k: tuple(v) if isinstance(v, list) else v for k, v in (self.module_params or {}).items()}
        return module_class(self.architecture)(n_chans=n_chans, n_outputs=2, n_times=n_times,
                                               sfreq=float(self.sfreq), **params)

    def fit(self, X, y, groups=None, times=None):
        """Train with early stopping on an inner validation split.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times)
            Preprocessed windows, volts.
        y : ndarray, shape (n_windows,)
            Two classes.
        groups : ndarray, shape (n_windows,), optional
            Subject of each window (validation split by subjects or by time within subjects).
        times : ndarray, shape (n_windows,), optional
            Scored instants in seconds (gap between training and validation windows).
        """
        import torch
        from tqdm.auto import tqdm

        from .eegnet_spatial_first import spatial_first
        from .splits import holdout_split

        device = resolve_device(self.device)
        X = check_window_stack(X, name="X", dtype=np.float32)  # the one float32 copy of the training set
        y = np.asarray(y)
        self.classes_ = np.unique(y)
        if self.classes_.size != 2:
            raise ValueError(f"y: expected 2 classes, got {self.classes_.size}")
        y01 = (y == self.classes_[1]).astype(np.int64)
        g = np.zeros(y.size) if groups is None else np.asarray(groups)
        if self.alignment not in ALIGNMENTS:
            raise ConfigError(f"alignment: expected one of {', '.join(ALIGNMENTS)}, got {self.alignment!r}")
        for stale in ("reference_", "_align"):  # a refit forgets the previous subject's alignment
            if hasattr(self, stale):
                delattr(self, stale)
        if self.alignment == "euclidean":
            X, references = _align_groups(X, g)
            if len(references) == 1:
                self._set_reference_matrix(next(iter(references.values())))
        # None draws a seed (sklearn's convention); either way the seed fixes the split and the weights alike
        seed = int(np.random.default_rng().integers(2**31)) if self.random_state is None else self.random_state
        train, valid = holdout_split(g, times, self.valid_fraction, self.valid_gap_s, seed)
        std = float(X[train].std())
        self.scale_ = 1.0 / std if std > 0 else 1.0
        counts = np.bincount(y01[train], minlength=2)
        if counts.min() == 0:  # too few targets, not a parameter: a training fold it happens in is skipped
            raise TooFewTargetsError("windows: expected both classes in the training part of the CNN's early-stopping "
                                     "split, got one; more emergencies (or recordings) are needed")
        self.class_weight_ = (counts.sum() / (2.0 * counts)).tolist()
        self.n_features_in_, self.n_times_ = X.shape[1], X.shape[2]
        scale = np.float32(self.scale_)

        # fork_rng: the seed is this fit's own; the caller's torch generator is left where it was
        with (torch_threads(self.n_threads or min(training_threads(), torch.get_num_threads())),
              torch.random.fork_rng(devices=[torch.device(device).index or 0] if device.startswith("cuda") else [])):
            torch.manual_seed(seed)
            module = self._build_module(X.shape[1], X.shape[2]).to(device)
            network = spatial_first(module)  # the same function, computed without EEGNet's largest maps
            x_tr = torch.from_numpy(X[train] * scale).to(device)
            y_tr = torch.from_numpy(y01[train]).to(device)
            x_va = torch.from_numpy(X[valid] * scale).to(device)
            y_va = torch.from_numpy(y01[valid]).to(device)
            weight = torch.tensor(self.class_weight_, dtype=torch.float32, device=device)
            criterion = torch.nn.CrossEntropyLoss(weight=weight)
            optimizer = torch.optim.AdamW(module.parameters(), lr=self.lr, weight_decay=self.weight_decay,
                                          fused=True)  # one kernel over all tensors; the same update to rounding
            self.history_ = []
            threshold, best_state, best_epoch, misses = math.inf, None, 0, 0
            bar = tqdm(total=self.max_epochs, desc=f"{self.architecture} epochs", unit="epoch",
                       disable=not self.progress, leave=False)
            try:
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message=".*padding='same'.*")
                    for epoch in range(1, self.max_epochs + 1):
                        train_loss = self._train_epoch(network, optimizer, criterion, x_tr, y_tr)
                        valid_loss = self._valid_loss(network, x_va, y_va, weight)
                        self.history_.append({"epoch": epoch, "train_loss": train_loss, "valid_loss": valid_loss})
                        bar.update(1)
                        bar.set_postfix(train_loss=f"{train_loss:.3f}", valid_loss=f"{valid_loss:.3f}")
                        if valid_loss < threshold:
                            threshold = valid_loss * (1.0 - EARLY_STOPPING_REL)
                            best_state = {k: v.detach().clone() for k, v in module.state_dict().items()}
                            best_epoch, misses = epoch, 0
                        else:
                            misses += 1
                            if misses == self.patience:
                                break
            finally:
                bar.close()
            if best_state is None:  # every validation loss NaN or infinite: the weights diverged
                raise ConfigError(f"{self.architecture}: expected a finite validation loss at some epoch, got "
                                  f"{self.history_[-1]['valid_loss']} after {len(self.history_)} epoch(s); "
                                  f"is lr {self.lr:g} too high?")
            if best_epoch != self.history_[-1]["epoch"]:
                module.load_state_dict(best_state)
        self.best_epoch_ = best_epoch
        self.module_ = module.eval()
        self.device_ = device
        return self

    def _train_epoch(self, module, optimizer, criterion, x, y) -> float:
        """One pass over the training windows in skorch's order and batches; the batch-size-weighted mean loss."""
        import torch

        module.train()
        # skorch's draws from torch's global generator: the DataLoader iterator's base seed, then the
        # RandomSampler's seed of this epoch's permutation
        _draw_seed()
        seed = _draw_seed()
        order = torch.randperm(x.shape[0], generator=torch.Generator().manual_seed(seed)).to(x.device)
        total = torch.zeros((), dtype=torch.float64, device=x.device)
        # braindecode drops the last incomplete batch (iterator_train__drop_last); kept when it is the only one
        n_used = max(x.shape[0] // self.batch_size * self.batch_size, min(x.shape[0], self.batch_size))
        for lo in range(0, n_used, self.batch_size):
            idx = order[lo:lo + self.batch_size]
            optimizer.zero_grad()
            loss = criterion(module(x[idx]), y[idx])
            loss.backward()
            optimizer.step()
            total += loss.detach() * idx.numel()  # no host sync per batch
        return float(total) / n_used

    def _valid_loss(self, module, x, y, weight) -> float:
        """skorch's ``valid_loss``: the weighted cross-entropy of each batch of `batch_size` windows, averaged
        over batches weighted by their size; computed from one forward pass without autograd."""
        import torch

        module.eval()
        _draw_seed()  # the validation DataLoader iterator's base seed
        with torch.inference_mode():
            logits = torch.cat([module(x[lo:lo + VALID_BATCH]) for lo in range(0, x.shape[0], VALID_BATCH)])
            losses = torch.nn.functional.cross_entropy(logits, y, weight=weight, reduction="none").double()
            w = weight[y].double()
            total = sum(lb.sum() / wb.sum() * lb.numel()
                        for lb, wb in zip(losses.split(self.batch_size), w.split(self.batch_size)))
        return float(total) / x.shape[0]

    @property
    def needs_reference(self) -> bool:
        """True when scoring without `groups` needs :meth:`set_reference` first (aligned, several subjects)."""
        check_is_fitted(self, "module_")
        return self.alignment == "euclidean" and not hasattr(self, "reference_")

    def set_reference(self, X):
        """Align windows scored from now on with the mean spatial covariance of `X`.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times)
            Preprocessed, unlabelled windows of the subject to be scored (a minute of driving or more).
        """
        check_is_fitted(self, "module_")
        if self.alignment != "euclidean":
            raise ModelError(f"set_reference: expected a model with alignment 'euclidean', got {self.alignment!r}")
        self._set_reference_matrix(mean_spatial_covariance(self._check_input(X)))
        return self

    def _set_reference_matrix(self, R: np.ndarray) -> None:
        self.reference_ = np.asarray(R, dtype=np.float64)
        self._align = alignment_matrix(self.reference_)

    def _check_input(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=np.float32)
        if X.ndim != 3 or X.shape[1:] != (self.n_features_in_, self.n_times_):
            raise ValueError(f"X: expected shape (n, {self.n_features_in_}, {self.n_times_}), got {X.shape}")
        return X

    def predict_proba(self, X, groups=None):
        """Softmax outputs, shape (n_windows, 2), float64, computed on ``device_``.

        Parameters
        ----------
        X : ndarray, shape (n_windows, n_channels, n_times)
            Preprocessed windows, volts.
        groups : ndarray, shape (n_windows,), optional
            With Euclidean alignment: align each group (subject) with its own windows instead of
            :attr:`reference_`.
        """
        from ..compiled import cnn_predict_proba
        from .eegnet_spatial_first import spatial_first

        check_is_fitted(self, "module_")
        X = self._check_input(X)
        if self.alignment == "euclidean":
            if groups is not None:
                X = _align_groups(X, np.asarray(groups))[0]
            elif hasattr(self, "reference_"):
                X = np.matmul(self._align, X)
            else:
                raise ModelError("aligned CNN: expected a reference of the scored subject, got none; call "
                                 "set_reference(unlabelled windows of that subject) before scoring")
        return cnn_predict_proba(spatial_first(self.module_), X * np.float32(self.scale_), n_threads=self.n_threads)

    def predict(self, X, groups=None):
        """Class labels, shape (n_windows,)."""
        return self.classes_[np.argmax(self.predict_proba(X, groups), axis=1)]

    # -- persistence (state_dict + JSON, never pickle) ---------------------------------------------------------
    def fitted_state(self) -> tuple[dict, dict]:
        """What saving needs: ``(state_dict, meta)``; the weights are CPU tensors, `meta` is JSON-ready (scale,
        shapes, classes, history, the device it was trained on)."""
        check_is_fitted(self, "module_")
        meta = {
            "input_scaling": "input * scale; scale = 1 / std of the training windows (one value, volts)",
            "scale": self.scale_, "classes": self.classes_.tolist(), "n_chans": int(self.n_features_in_),
            "n_times": int(self.n_times_), "class_weight": self.class_weight_, "history": self.history_,
            "best_epoch": self.best_epoch_, "device": getattr(self, "device_", "cpu"),
        }
        if hasattr(self, "reference_"):
            meta["reference"] = self.reference_.tolist()
        return {k: v.detach().cpu() for k, v in self.module_.state_dict().items()}, meta

    @classmethod
    def from_fitted(cls, params: dict, meta: dict, state_dict: dict, device: str = "cpu") -> CNNClassifier:
        """Rebuild a fitted classifier from its parameters, :meth:`fitted_state` meta and weights.

        Parameters
        ----------
        params : dict
            Constructor parameters (``get_params()``); their ``device`` is replaced by `device`.
        meta : dict
            From :meth:`fitted_state`.
        state_dict : dict
            Weights on any device.
        device : str
            Where the rebuilt network scores (default the CPU, whatever it was trained on).

        Raises
        ------
        RuntimeError
            When `state_dict` does not fit the rebuilt architecture (torch's message names the tensors).
        ConfigError
            For a device this machine does not have.
        """
        est = cls(**{**params, "device": device})
        est.device_ = resolve_device(device)
        module = est._build_module(int(meta["n_chans"]), int(meta["n_times"]))
        module.load_state_dict(state_dict, strict=True)
        est.module_ = module.to(est.device_).eval()
        est.scale_ = float(meta["scale"])
        est.classes_ = np.asarray(meta["classes"])
        est.n_features_in_ = int(meta["n_chans"])
        est.n_times_ = int(meta["n_times"])
        est.class_weight_ = list(meta["class_weight"])
        est.history_ = list(meta["history"])
        est.best_epoch_ = int(meta["best_epoch"])
        if "reference" in meta:
            est._set_reference_matrix(np.asarray(meta["reference"], dtype=np.float64))
        return est


def _align_groups(X: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, dict]:
    """Each group's windows aligned with its own mean spatial covariance; also returns the references by group."""
    out = np.empty_like(X)
    references = {}
    for g in np.unique(groups):
        m = groups == g
        references[g] = mean_spatial_covariance(X[m])
        out[m] = np.matmul(alignment_matrix(references[g]), X[m])
    return out, references
