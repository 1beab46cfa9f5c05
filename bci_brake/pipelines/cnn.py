"""braindecode CNNs (EEGNet, EEGInceptionERP) as a scikit-learn classifier, trained on CPU with skorch.

Training choices, all recorded in the model card:

- input scaling: every window is multiplied by ``scale_ = 1 / std`` of the training input (one number for all
  channels, so the topography the networks learn from is kept; volts become unit-variance values);
- class imbalance: cross-entropy weighted ``n / (2 n_c)`` per class (one emergency every ~30 s against
  continuous driving), so the softmax estimates the posterior under equal class priors like the other pipelines;
- early stopping on ``valid_loss`` of an inner validation split that holds out whole subjects (at least three
  subjects) or each subject's last windows in time with a gap (see
  :func:`~bci_brake.pipelines.splits.holdout_split`); the best epoch's weights are kept;
- reproducibility: ``torch.manual_seed(random_state)`` before the network is built and ``n_threads`` torch
  threads during fit and predict (restored afterwards), so a run is the same on the same machine.

Weights are saved as a ``state_dict`` (no pickled objects) and restored with ``torch.load(weights_only=True)``
into a network rebuilt from the card's configuration (:meth:`CNNClassifier.from_fitted`).
"""

from __future__ import annotations

import contextlib
import os
import warnings

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.validation import check_is_fitted

ARCHITECTURES = ("EEGNet", "EEGInceptionERP")


def module_class(architecture: str):
    """The braindecode model class of `architecture`."""
    if architecture not in ARCHITECTURES:
        raise ValueError(f"architecture: expected one of {', '.join(ARCHITECTURES)}, got {architecture!r}")
    with warnings.catch_warnings():  # braindecode's import emits MNE montage deprecation warnings
        warnings.simplefilter("ignore")
        import braindecode.models as models
    return getattr(models, architecture)


@contextlib.contextmanager
def _torch_threads(n: int | None):
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n or min(4, os.cpu_count() or 1))
    try:
        yield
    finally:
        torch.set_num_threads(before)


class CNNClassifier(ClassifierMixin, BaseEstimator):
    """A braindecode CNN trained through :class:`braindecode.EEGClassifier`.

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
        Torch threads during fit and predict (default ``min(4, cpu_count)``).
    random_state : int
    progress : bool
        Show a progress bar with one step per epoch.

    Attributes
    ----------
    module_ : torch.nn.Module
        The trained network (eval mode), best validation epoch.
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
        Epoch whose weights were kept (1-based).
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
        from braindecode import EEGClassifier
        from skorch.callbacks import Callback, EarlyStopping
        from skorch.dataset import Dataset
        from skorch.helper import predefined_split
        from tqdm.auto import tqdm

        from .splits import holdout_split

        X = np.asarray(X, dtype=np.float32)
        y = np.asarray(y)
        if X.ndim != 3:
            raise ValueError(f"X: expected shape (n_windows, n_channels, n_times), got {X.shape}")
        self.classes_ = np.unique(y)
        if self.classes_.size != 2:
            raise ValueError(f"y: expected 2 classes, got {self.classes_.size}")
        y01 = (y == self.classes_[1]).astype(np.int64)
        g = np.zeros(y.size) if groups is None else np.asarray(groups)
        train, valid = holdout_split(g, times, self.valid_fraction, self.valid_gap_s, self.random_state)
        std = float(X[train].std())
        self.scale_ = 1.0 / std if std > 0 else 1.0
        Xs = X * np.float32(self.scale_)
        counts = np.bincount(y01[train], minlength=2)
        if counts.min() == 0:
            raise ValueError("y: expected both classes in the training part of the validation split, got one")
        self.class_weight_ = (counts.sum() / (2.0 * counts)).tolist()
        self.n_features_in_, self.n_times_ = X.shape[1], X.shape[2]

        bar = tqdm(total=self.max_epochs, desc=f"{self.architecture} epochs", unit="epoch",
                   disable=not self.progress, leave=False)

        class _EpochBar(Callback):
            def on_epoch_end(self, net, **kwargs):
                h = net.history[-1]
                bar.update(1)
                bar.set_postfix(train_loss=f"{h['train_loss']:.3f}", valid_loss=f"{h['valid_loss']:.3f}")

        with _torch_threads(self.n_threads):
            torch.manual_seed(self.random_state)
            net = EEGClassifier(
                self._build_module(X.shape[1], X.shape[2]),
                criterion=torch.nn.CrossEntropyLoss,
                criterion__weight=torch.tensor(self.class_weight_, dtype=torch.float32),
                optimizer=torch.optim.AdamW,
                optimizer__lr=self.lr,
                optimizer__weight_decay=self.weight_decay,
                batch_size=self.batch_size,
                max_epochs=self.max_epochs,
                train_split=predefined_split(Dataset(Xs[valid], y01[valid])),
                callbacks=[
                    ("early_stopping", EarlyStopping(monitor="valid_loss", patience=self.patience,
                                                     load_best=True)),
                    ("epoch_bar", _EpochBar()),
                ],
                classes=[0, 1],
                device="cpu",
                verbose=0,
            )
            try:
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message=".*padding='same'.*")
                    net.fit(Xs[train], y01[train])
            finally:
                bar.close()
        self.history_ = [{"epoch": int(h["epoch"]), "train_loss": float(h["train_loss"]),
                          "valid_loss": float(h["valid_loss"])} for h in net.history]
        self.best_epoch_ = int(min(self.history_, key=lambda h: h["valid_loss"])["epoch"])
        self.module_ = net.module_.eval()
        return self

    def predict_proba(self, X):
        """Softmax outputs, shape (n_windows, 2), float64."""
        import torch

        check_is_fitted(self, "module_")
        X = np.asarray(X, dtype=np.float32)
        if X.ndim != 3 or X.shape[1:] != (self.n_features_in_, self.n_times_):
            raise ValueError(f"X: expected shape (n, {self.n_features_in_}, {self.n_times_}), got {X.shape}")
        out = []
        with _torch_threads(self.n_threads), torch.inference_mode():
            for lo in range(0, X.shape[0], 1024):
                xb = torch.from_numpy(X[lo:lo + 1024] * np.float32(self.scale_))
                out.append(torch.softmax(self.module_(xb), dim=1).double().numpy())
        return np.concatenate(out)

    def predict(self, X):
        """Class labels, shape (n_windows,)."""
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    # -- persistence (state_dict + JSON, never pickle) ---------------------------------------------------------
    def fitted_state(self) -> tuple[dict, dict]:
        """What saving needs: ``(state_dict, meta)``; `meta` is JSON-ready (scale, shapes, classes, history)."""
        check_is_fitted(self, "module_")
        meta = {
            "input_scaling": "input * scale; scale = 1 / std of the training windows (one value, volts)",
            "scale": self.scale_, "classes": self.classes_.tolist(), "n_chans": int(self.n_features_in_),
            "n_times": int(self.n_times_), "class_weight": self.class_weight_, "history": self.history_,
            "best_epoch": self.best_epoch_,
        }
        return self.module_.state_dict(), meta

    @classmethod
    def from_fitted(cls, params: dict, meta: dict, state_dict: dict) -> CNNClassifier:
        """Rebuild a fitted classifier from its parameters, :meth:`fitted_state` meta and weights.

        Raises
        ------
        RuntimeError
            When `state_dict` does not fit the rebuilt architecture (torch's message names the tensors).
        """
        est = cls(**params)
        module = est._build_module(int(meta["n_chans"]), int(meta["n_times"]))
        module.load_state_dict(state_dict, strict=True)
        est.module_ = module.eval()
        est.scale_ = float(meta["scale"])
        est.classes_ = np.asarray(meta["classes"])
        est.n_features_in_ = int(meta["n_chans"])
        est.n_times_ = int(meta["n_times"])
        est.class_weight_ = list(meta["class_weight"])
        est.history_ = list(meta["history"])
        est.best_epoch_ = int(meta["best_epoch"])
        return est
