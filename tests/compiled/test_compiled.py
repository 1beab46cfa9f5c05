"""The fast scoring paths against the stock libraries they replace: pyRiemann / scikit-learn for the Riemannian
pipelines, braindecode / skorch for CNN inference; the thread policy; the benchmark modules' row format."""

from __future__ import annotations

import functools
import threading
import warnings

import numpy as np
import pytest
from pyriemann.classification import MDM
from pyriemann.estimation import XdawnCovariances
from pyriemann.preprocessing import Whitening
from pyriemann.tangentspace import TangentSpace
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer, StandardScaler

from bci_brake import threads
from bci_brake.compiled import CHUNK, compile_fast_classifier, compile_fast_path
from bci_brake.pipelines.calibration import PlattCalibratedClassifier
from bci_brake.pipelines.riemann import RecenteredClassifier
from bci_brake.preprocessing import Preprocessor
from bci_brake.validation import ConfigError, ValidationError

N_MODELS = 50
TOL = 1e-9
KINDS = ("ts-lr", "ts-lda", "ts-scaler-lr", "whitening-ts-lr", "mdm", "recentered-ts-lr", "platt-mdm",
         "platt-recentered-mdm", "ts-unit-scaler-lr")


def _windows(rng, n, n_channels, n_times, y=None, erp=None):
    """Gaussian raw windows (float32 volts, 10 µV), plus a class-1 evoked pattern at the end of the window."""
    X = rng.standard_normal((n, n_channels, n_times)).astype(np.float32) * np.float32(1e-5)
    if y is not None:
        X[y == 1] += erp
    return X


@functools.cache
def _random_model(seed: int):
    """A fitted (preprocessor, estimator, n_times, test windows) drawn at random: channels, window lengths,
    reference, nfilter, covariance estimator, class balance and pipeline kind."""
    rng = np.random.default_rng(seed)
    kind = KINDS[seed % len(KINDS)]
    reference = "average" if rng.random() < 0.5 else None
    if kind in ("ts-scaler-lr", "ts-unit-scaler-lr"):
        # after the common average reference Xdawn's first filter is the constant vector: its features are
        # rounding noise, which a StandardScaler would blow up in the stock pipeline itself
        reference = None
    pre = Preprocessor(window_s=float(rng.choice([0.5, 0.6, 0.8])), reference=reference).fit()
    n_times = pre.min_raw_samples() + int(rng.integers(0, 100))
    n_channels = int(rng.integers(8, 61))
    nfilter = min(int(rng.integers(2, 7)), (n_channels - 1) // 2)  # 2 × nfilter independent components
    # with the average reference the channels have rank n - 1 and Xdawn's constant filter gives a zero row:
    # only shrinkage estimators keep the super-trial covariance positive definite
    estimator = str(rng.choice(["oas", "lwf"] if reference else ["scm", "cov", "oas", "lwf"]))
    n = 100
    y = (rng.random(n) < rng.uniform(0.15, 0.85)).astype(int)
    y[:2] = [0, 1]
    erp = (3e-6 * np.outer(rng.standard_normal(n_channels), np.hanning(60))).astype(np.float32)
    erp = np.pad(erp, ((0, 0), (n_times - 60, 0)))
    X = _windows(rng, n, n_channels, n_times, y, erp)
    Xp = pre.transform(X)
    xdawn = XdawnCovariances(nfilter, estimator=estimator, xdawn_estimator="oas" if reference else "scm")
    lr = LogisticRegression(C=float(10 ** rng.uniform(-1, 2)), class_weight="balanced", max_iter=1000)
    if kind == "ts-lr":
        est = make_pipeline(xdawn, TangentSpace(), lr)
    elif kind == "ts-lda":
        ts = TangentSpace(metric={"mean": "logeuclid", "map": "riemann"})  # the reference's metric is free
        est = make_pipeline(xdawn, ts, LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto"))
    elif kind == "ts-scaler-lr":
        est = make_pipeline(xdawn, TangentSpace(), StandardScaler(), lr)
    elif kind == "ts-unit-scaler-lr":  # scales without centring: sklearn still stores mean_, never subtracts it
        ts = TangentSpace(metric={"mean": "euclid", "map": "riemann"})  # the features' mean is then far from 0
        est = make_pipeline(xdawn, ts, StandardScaler(with_mean=False), lr)
    elif kind == "whitening-ts-lr":
        est = make_pipeline(xdawn, Whitening(metric="riemann"), TangentSpace(), lr)
    elif kind == "mdm":
        est = make_pipeline(xdawn, MDM())
    elif kind == "recentered-ts-lr":
        est = RecenteredClassifier(make_pipeline(xdawn), make_pipeline(TangentSpace(), lr))
    elif kind == "platt-mdm":
        est = PlattCalibratedClassifier(make_pipeline(xdawn, MDM()), n_splits=2)
    else:
        est = PlattCalibratedClassifier(RecenteredClassifier(make_pipeline(xdawn), make_pipeline(MDM())),
                                        n_splits=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est.fit(Xp, y)
    X_test = _windows(rng, 97, n_channels, n_times, (rng.random(97) < 0.5).astype(int), erp)
    return pre, est, n_times, X_test, kind


def _stock(pre, est, X):
    return est.predict_proba(pre.transform(X))[:, 1]


@pytest.fixture(scope="module")
def models():
    """One random model of each kind (seeds 0 .. len(KINDS) - 1)."""
    return [_random_model(seed) for seed in range(len(KINDS))]


def _check_parity(models):
    worst = {}
    for pre, est, n_times, X, kind in models:
        scorer = compile_fast_path(pre, est, n_times)
        assert scorer is not None, kind
        ref = _stock(pre, est, X)
        got = scorer(X)
        assert got.shape == ref.shape and got.dtype == np.float64
        Xp = pre.transform(X)
        classifier = compile_fast_classifier(est, Xp.shape[-1])  # the classifier alone, on preprocessed windows
        dp = max(np.max(np.abs(got - ref)), np.max(np.abs(classifier(Xp) - ref)))
        worst[kind] = max(worst.get(kind, 0.0), float(dp))
        assert 0.01 < ref.std() or kind.startswith("platt"), "the test model should not be constant"
    assert set(worst) == set(KINDS)
    assert max(worst.values()) <= TOL, worst


def test_parity_with_stock_pyriemann_one_model_per_kind(models):
    _check_parity(models)


@pytest.mark.slow
def test_parity_with_stock_pyriemann_over_many_random_models():
    _check_parity([_random_model(seed) for seed in range(N_MODELS)])


def test_single_window_and_float64_input_match_the_batch(models):
    pre, est, n_times, X, _ = models[0]
    scorer = compile_fast_path(pre, est, n_times)
    batch = scorer(X)
    assert np.array_equal(scorer(X.astype(np.float64)), batch)
    singles = np.array([scorer(X[i : i + 1])[0] for i in range(5)])
    np.testing.assert_allclose(singles, batch[:5], rtol=0, atol=1e-13)


def test_chunk_workers_give_the_same_result_as_one_thread(models, monkeypatch):
    pre, est, n_times, X, _ = models[1]
    scorer = compile_fast_path(pre, est, n_times)
    X = np.concatenate([X] * 3)  # > 2 chunks
    assert X.shape[0] > 2 * CHUNK
    monkeypatch.setenv(threads.ENV_THREADS, "1")
    one = scorer(X)
    monkeypatch.setenv(threads.ENV_THREADS, "2")
    if threads.blas_threads() < 2:
        monkeypatch.setattr(threads, "blas_threads", lambda: 2)
    assert threads.chunk_workers() == 2
    two = scorer(X)
    assert np.array_equal(one, two)


def test_score_gives_the_same_bits_and_the_stock_quality_in_one_pass(models, monkeypatch):
    from bci_brake.preprocessing import window_quality

    pre, est, n_times, X, _ = models[2]
    X = np.concatenate([X] * 3).astype(np.float32)  # several chunks, on the chunk workers
    X[3] *= 1e3  # an artifact: peak-to-peak far beyond the limit after preprocessing
    X[5, 2] = X[5, 2].mean()  # a flat raw channel
    monkeypatch.setenv(threads.ENV_THREADS, "2")
    scorer = compile_fast_path(pre, est, n_times)
    p, quality = scorer.score(X, n_eeg=X.shape[1])
    assert np.array_equal(p, scorer(X))
    np.testing.assert_array_equal(quality, window_quality(pre.transform(X), X))
    assert quality[3] == quality[5] == "artifact" and (quality == "ok").sum() == len(X) - 2
    _, eeg_only = scorer.score(X, n_eeg=2)  # the rule reads the first n_eeg rows' amplitudes (not aux rows)
    np.testing.assert_array_equal(eeg_only, window_quality(pre.transform(X)[:, :2], X))


def _score_in_child(scorer, X, queue):
    queue.put(scorer(X))


def test_chunk_pool_works_in_a_forked_child(models, monkeypatch):
    import multiprocessing

    pre, est, n_times, X, _ = models[0]
    scorer = compile_fast_path(pre, est, n_times)
    X = np.concatenate([X] * 2)
    monkeypatch.setattr(threads, "chunk_workers", lambda: 2)
    expected = scorer(X)  # the parent's pool now has threads, which a forked child does not inherit
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_score_in_child, args=(scorer, X, queue))
    child.start()
    try:
        got = queue.get(timeout=60)
        child.join(10)
    finally:
        if child.is_alive():
            child.kill()
    assert child.exitcode == 0
    assert np.array_equal(got, expected)


@pytest.mark.parametrize("i", [KINDS.index("ts-lr"), KINDS.index("mdm"), KINDS.index("recentered-ts-lr")])
def test_continuous_equals_stock_on_the_cut_windows(models, i):
    pre, est, n_times, X, _ = models[i]
    rng = np.random.default_rng(100 + i)
    data = rng.standard_normal((X.shape[1], 30 * 200)) * 1e-5
    data += 2e-5  # a DC offset: the steady-state start must handle it
    ends = np.arange(n_times - 1, data.shape[1], 13)
    scorer = compile_fast_path(pre, est, n_times)
    windows = np.stack([data[:, e - n_times + 1 : e + 1] for e in ends])
    got = scorer.continuous(data.astype(np.float32), ends)
    ref = _stock(pre, est, windows.astype(np.float32))
    assert got.shape == ends.shape
    assert np.max(np.abs(got - ref)) <= TOL


def test_wrong_window_shape_is_a_validation_error(models):
    pre, est, n_times, X, _ = models[0]
    scorer = compile_fast_path(pre, est, n_times)
    with pytest.raises(ValidationError, match="windows: expected shape"):
        scorer(X[:, :, 1:])
    with pytest.raises(ValidationError, match="data: expected shape"):
        scorer.continuous(X[0, 1:], np.array([n_times - 1]))
    data = X[0]
    assert scorer.continuous(data, np.array([], dtype=int)).shape == (0,)
    for bad in ([n_times - 2], [n_times]):  # starts before the recording / ends after it
        with pytest.raises(ValidationError, match="ends: expected windows inside the recording"):
            scorer.continuous(data, np.array(bad))
    with pytest.raises(ValidationError, match="ends: expected a 1-D array"):
        scorer.continuous(data, np.array([n_times - 1.0]))


def _fitted(pipe, seed=3, n_channels=12, reference=None, groups=None):
    rng = np.random.default_rng(seed)
    pre = Preprocessor(reference=reference).fit()
    n_times = pre.min_raw_samples() + 40
    y = np.tile([0, 1], 60)
    erp = np.pad((3e-6 * np.outer(rng.standard_normal(n_channels), np.hanning(60))).astype(np.float32),
                 ((0, 0), (n_times - 60, 0)))
    X = _windows(rng, y.size, n_channels, n_times, y, erp)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if groups is None:
            pipe.fit(pre.transform(X), y)
        else:
            pipe.fit(pre.transform(X), y, groups=groups)
    return pre, pipe, n_times


@pytest.mark.parametrize(
    "make",
    [
        lambda: make_pipeline(XdawnCovariances(2, estimator="sch"), TangentSpace(), LogisticRegression()),
        lambda: make_pipeline(XdawnCovariances(2), TangentSpace(metric="logeuclid"), LogisticRegression()),
        lambda: make_pipeline(XdawnCovariances(2), TangentSpace(tsupdate=True), LogisticRegression()),
        lambda: make_pipeline(XdawnCovariances(2), TangentSpace(), FunctionTransformer(), LogisticRegression()),
        lambda: make_pipeline(XdawnCovariances(2), MDM(metric="logeuclid")),
        lambda: make_pipeline(XdawnCovariances(2), TangentSpace()),
    ],
    ids=["sch-covariances", "logeuclid-map", "tsupdate", "unknown-step", "mdm-logeuclid", "no-classifier"],
)
def test_unsupported_pipelines_compile_to_none(make):
    pre, pipe, n_times = _fitted(make())
    assert compile_fast_path(pre, pipe, n_times) is None


def test_recentered_model_without_reference_compiles_to_none():
    est = RecenteredClassifier(make_pipeline(XdawnCovariances(2)), make_pipeline(TangentSpace(),
                                                                                LogisticRegression()))
    pre, est, n_times = _fitted(est, groups=np.repeat(["a", "b", "c"], 40))
    assert est.needs_reference
    assert compile_fast_path(pre, est, n_times) is None


def test_other_preprocessors_and_estimators_compile_to_none():
    pre, pipe, n_times = _fitted(make_pipeline(XdawnCovariances(2), TangentSpace(), LogisticRegression()))
    assert compile_fast_path(pre, pipe, n_times) is not None
    assert compile_fast_path(object(), pipe, n_times) is None
    assert compile_fast_path(pre, LogisticRegression(), n_times) is None
    assert compile_fast_path(pre, pipe, n_times + 1) is not None  # a longer raw window: more filter context
    unfitted = make_pipeline(XdawnCovariances(2), TangentSpace(), LogisticRegression())
    assert compile_fast_path(pre, unfitted, n_times) is None
    longer = Preprocessor(window_s=pre.window_s + 0.1).fit()  # prototypes no longer match the model input
    assert compile_fast_path(longer, pipe, n_times + 40) is None


# -- the bundle uses the fast path ---------------------------------------------------------------------------
def _bundle(pre, est, n_times, n_channels):
    from bci_brake.bundle import ModelBundle
    from bci_brake.channels import EEG_60
    from bci_brake.windows import WindowSpec

    spec = WindowSpec(window_s=pre.window_s, context_s=n_times / pre.sfreq - pre.window_s)
    card = {"name": "fast-test", "version": 1, "pipeline": {"name": "riemann-xdawn-ts"},
            "ch_names": list(EEG_60[:n_channels]), "sfreq": pre.sfreq, "n_times": n_times,
            "window_spec": spec.to_dict(), "preprocessing": pre.describe(), "threshold": 0.5, "files": {}}
    return ModelBundle(pre, est, spec, card)


@pytest.mark.parametrize("kind", ["ts-lr", "platt-mdm"])
def test_model_bundle_scores_through_the_fast_path(models, kind, monkeypatch):
    pre, est, n_times, X, _ = models[KINDS.index(kind)]
    ref = _stock(pre, est, X)
    bundle = _bundle(pre, est, n_times, X.shape[1])

    def refuse(*args, **kwargs):
        raise AssertionError("the stock estimator was called")

    monkeypatch.setattr(type(est), "predict_proba", refuse)
    got = bundle.predict_proba(X)
    assert np.max(np.abs(got - ref)) <= TOL
    assert np.max(np.abs(bundle.predict_proba(X[0]) - ref[:1])) <= TOL  # one 2-D window


@pytest.mark.slow
def test_trained_bundle_scores_through_the_fast_path_before_and_after_reload(riemann_bundle, sim_dataset,
                                                                              tmp_path, monkeypatch):
    import bci_brake as bb

    model = riemann_bundle
    recs = bb.read_dataset(sim_dataset)
    ws = bb.extract_windows(recs, bb.WindowSpec())
    ref = _stock(model.preprocessor, model.estimator, ws.X)
    model.save(tmp_path / "model")
    loaded = bb.load_model(tmp_path / "model")
    data = recs[0].eeg_data(model.ch_names)
    ends = np.arange(model.n_times - 1, data.shape[1], 10)
    windows = np.stack([data[:, e - model.n_times + 1 : e + 1] for e in ends])
    ref_continuous = _stock(model.preprocessor, model.estimator, windows)

    def refuse(*args, **kwargs):
        raise AssertionError("the stock estimator was called")

    monkeypatch.setattr(type(model.estimator), "predict_proba", refuse)
    for bundle in (model, loaded):
        assert np.max(np.abs(bundle.predict_proba(ws.X) - ref)) <= TOL
    scorer = compile_fast_path(loaded.preprocessor, loaded.estimator, loaded.n_times)
    assert np.max(np.abs(scorer.continuous(data, ends) - ref_continuous)) <= TOL


# -- thread policy ---------------------------------------------------------------------------------------------
def test_scoring_threads_reads_the_environment(monkeypatch):
    monkeypatch.delenv(threads.ENV_THREADS, raising=False)
    assert 1 <= threads.scoring_threads() <= 2
    monkeypatch.setenv(threads.ENV_THREADS, "3")
    assert threads.scoring_threads() == 3
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv(threads.ENV_THREADS, bad)
        with pytest.raises(ConfigError, match=threads.ENV_THREADS):
            threads.scoring_threads()


def test_training_threads_leave_half_the_cores(monkeypatch):
    monkeypatch.delenv(threads.ENV_THREADS, raising=False)
    for cores, expected in ((1, 1), (2, 1), (3, 1), (4, 2), (16, 2)):
        monkeypatch.setattr(threads, "usable_cores", lambda c=cores: c)
        assert threads.training_threads() == expected
    monkeypatch.setenv(threads.ENV_THREADS, "3")
    assert threads.training_threads() == 3


def test_usable_cores_are_the_affinity_not_the_machine(monkeypatch):
    monkeypatch.delenv(threads.ENV_THREADS, raising=False)
    if hasattr(threads.os, "sched_getaffinity"):
        monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: {0})
        monkeypatch.setattr(threads.os, "cpu_count", lambda: 64)
        assert threads.usable_cores() == 1  # a process pinned to one core of 64 (taskset, a container's CPU set)
        assert threads.scoring_threads() == 1
    monkeypatch.delattr(threads.os, "sched_getaffinity", raising=False)
    monkeypatch.setattr(threads.os, "cpu_count", lambda: None)
    assert threads.usable_cores() == 1


def test_chunk_workers_respect_an_outer_blas_limit(monkeypatch):
    from threadpoolctl import threadpool_limits

    monkeypatch.setenv(threads.ENV_THREADS, "2")
    with threadpool_limits(1, user_api="blas"):
        assert threads.blas_threads() == 1
        assert threads.chunk_workers() == 1


def test_torch_threads_is_per_calling_thread():
    import torch

    before = torch.get_num_threads()
    seen = []

    def other():
        with threads.torch_threads(1):
            seen.append(torch.get_num_threads())

    with threads.torch_threads(2) as n:
        t = threading.Thread(target=other)
        t.start()
        t.join(5)
        assert n == 2 and torch.get_num_threads() == 2  # the other thread's block did not change ours
    assert seen == [1]
    assert torch.get_num_threads() == before


def test_torch_threads_caps_and_restores():
    import torch

    before = torch.get_num_threads()
    with threads.torch_threads(1) as n:
        assert n == 1 and torch.get_num_threads() == 1
        with threads.torch_threads() as inner:  # default is capped by the current setting
            assert inner == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


# -- CNN inference ---------------------------------------------------------------------------------------------
def test_cnn_predict_proba_matches_braindecode_eegclassifier():
    import torch
    from braindecode import EEGClassifier
    from braindecode.models import EEGNet

    from bci_brake.compiled import cnn_predict_proba

    torch.manual_seed(0)
    module = EEGNet(n_chans=16, n_outputs=2, n_times=60, sfreq=100.0)
    clf = EEGClassifier(module, batch_size=64, device="cpu", train_split=None)
    clf.initialize()
    X = np.random.default_rng(0).standard_normal((150, 16, 60)).astype(np.float32)
    ref = clf.predict_proba(X)
    got = cnn_predict_proba(clf.module_, X, batch_size=32)
    assert got.shape == (150, 2) and got.dtype == np.float64
    np.testing.assert_allclose(got.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(got, ref, atol=1e-5)
    assert not torch.is_inference_mode_enabled()
    with pytest.raises(ValidationError, match="X: expected shape"):
        cnn_predict_proba(clf.module_, X[:0])
    with pytest.raises(ValidationError, match="batch_size"):
        cnn_predict_proba(clf.module_, X, batch_size=0)


# -- benchmarks ------------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", ["bench_riemann_scoring", "bench_cnn_scoring", "bench_preprocessing"])
def test_benchmark_quick_rows_are_well_formed(name):
    import importlib

    rows = importlib.import_module(f"benchmarks.{name}").run(quick=True)
    assert rows
    for r in rows:
        assert set(r) == {"benchmark", "metric", "unit", "peer", "ours", "ratio", "note"}
        assert isinstance(r["ours"], float) and np.isfinite(r["ours"]) and r["ours"] > 0
        if r["peer"] is not None:
            assert np.isfinite(r["peer"]) and r["peer"] > 0 and r["ratio"] > 0


@pytest.mark.integration
def test_the_dask_benchmark_leaves_no_scratch_space_behind(tmp_path, monkeypatch):
    """Before, dask's LocalCluster wrote its ``dask-scratch-space`` lock files in the system's temporary folder,
    where they stayed after the benchmark."""
    import tempfile
    from types import SimpleNamespace

    import pandas as pd

    import bci_brake
    from bci_brake.parallel import run_tasks
    from benchmarks import bench_evaluation

    def evaluate(recordings, scheduler=None, **kw):  # the folds stand in for a one-task run on the same cluster
        if scheduler is not None:
            assert run_tasks(abs, [-1], scheduler="local:1", progress=False) == [1]
        return SimpleNamespace(results=pd.DataFrame({"auc": [0.5]})), 1.0

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(bci_brake, "simulate", lambda *a, **k: None)
    monkeypatch.setattr(bci_brake, "read_dataset", lambda *a, **k: [])
    monkeypatch.setattr(bench_evaluation, "_evaluate", evaluate)
    assert len(bench_evaluation.run(quick=True)) == 2
    assert list(tmp_path.iterdir()) == []


def test_a_benchmark_row_of_an_auc_shows_no_ratio():
    """Before, the CNN training benchmark printed ours/peer of two AUCs as a speed-up (0.587 / 0.587: 1.0×), where
    the README's table shows none."""
    from benchmarks.common import format_table, row

    auc = row("cnn training", "held-out AUC", "AUC", 0.6, 0.5, ratio=False)
    assert auc["ratio"] is None and auc["peer"] == 0.5
    assert format_table([auc]).splitlines()[-1] == "| cnn training | held-out AUC (AUC) | 0.5 | 0.6 | — |  |"
    assert row("cnn training", "fit", "s", 2.0, 5.0, higher_is_better=False)["ratio"] == 2.5


def test_benchmark_table_keeps_a_pipe_inside_a_cell():
    """Before, labeling's note "max |Δp| 3.5e-12" was pasted as is: its pipes split the row into 8 Markdown cells,
    so a rendered table dropped the largest probability difference."""
    import re

    from benchmarks.common import format_table, row

    line = format_table([row("labeling", "wall time", "s", 2.0, 5.0, False, "max |Δp| 3.5e-12")]).splitlines()[-1]
    cells = re.split(r"(?<!\\)\|", line)[1:-1]
    assert len(cells) == 6 and cells[-1].strip() == r"max \|Δp\| 3.5e-12"


@pytest.mark.slow
@pytest.mark.parametrize(("name", "ours"), [("bench_riemann_scoring", "compile_fast_classifier"),
                                            ("bench_cnn_scoring", "cnn_predict_proba")])
def test_scoring_benchmarks_refuse_to_time_a_path_that_gives_other_answers(name, ours, monkeypatch):
    """Before, a fast path that computed something else was timed against the peer all the same."""
    import importlib

    import bci_brake.compiled

    def wrong(*args, **kwargs):
        return (lambda X: np.full(len(X), 0.5)) if ours == "compile_fast_classifier" else np.full((16, 2), 0.5)

    monkeypatch.setattr(bci_brake.compiled, ours, wrong)
    with pytest.raises(AssertionError, match="peer and ours differ by"):
        importlib.import_module(f"benchmarks.{name}").run(quick=True)

@pytest.mark.slow
def test_labeling_benchmark_refuses_to_time_labels_that_differ(monkeypatch):
    """Before, the largest |Δp| against the per-window peers was printed in a note and the run went on."""
    import bci_brake
    from benchmarks import bench_labeling

    label_frames = bci_brake.label_frames

    def shifted(*args, **kwargs):  # a labeler whose p is 1e-6 off the windows it claims to score
        labels = label_frames(*args, **kwargs)
        return labels.assign(p_eeg=labels["p_eeg"] + 1e-6)

    monkeypatch.setattr(bci_brake, "label_frames", shifted)
    with pytest.raises(AssertionError, match=r"labels: peer and ours differ by 1e-06 in p \(> 1e-09\)"):
        bench_labeling.run(quick=True)


@pytest.mark.slow
def test_preprocessing_benchmark_refuses_to_time_continuous_windows_that_differ(monkeypatch):
    """Before, only the per-window row was checked against the peer: a continuous path that cut other windows
    was timed against it all the same."""
    from bci_brake.preprocessing import Preprocessor
    from benchmarks import bench_preprocessing

    iter_continuous = Preprocessor.iter_transform_continuous

    def shifted(self, data, ends, n_times, chunk=2048):
        return iter_continuous(self, data, np.minimum(ends + 1, data.shape[1] - 1), n_times, chunk)

    monkeypatch.setattr(Preprocessor, "iter_transform_continuous", shifted)
    with pytest.raises(AssertionError, match="transform_continuous and ours differ by"):
        bench_preprocessing.run(quick=True)


def test_readme_names_the_peer_of_the_recording_row_as_the_benchmark_runs_it():
    """Before, the README's speed table called the peer of the 10-min recording row per-window, while the
    benchmark gives it the recording filtered once (``iter_transform_continuous``) before stock pyRiemann."""
    import inspect
    from pathlib import Path

    from benchmarks import bench_riemann_scoring

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    line = next(ln for ln in readme.splitlines() if ln.startswith("| Xdawn+TS+LR, 10-min recording"))
    assert "pre.iter_transform_continuous(data, ends, n_times)" in inspect.getsource(bench_riemann_scoring.run)
    assert "per-window" not in line and "`iter_transform_continuous` + stock pyRiemann" in line


@pytest.mark.parametrize("argv", [["--help"], ["--quik"], ["nope"], [""], ["riemann", " "]])
def test_benchmark_entry_points_parse_their_arguments_before_running(argv, monkeypatch, capsys):
    """``--help``, a mistyped option or an unknown name ends in a usage line: before, each ran every benchmark."""
    import types

    import benchmarks.__main__ as bench_main
    from benchmarks.common import main_for

    ran = []
    monkeypatch.setattr(bench_main, "importlib", types.SimpleNamespace(import_module=ran.append))
    with pytest.raises(SystemExit) as exc:
        bench_main.main(argv)
    assert exc.value.code == (0 if argv == ["--help"] else 2) and not ran
    with pytest.raises(SystemExit):
        main_for(lambda quick: ran.append(quick) or [], argv)
    assert not ran
    out = capsys.readouterr()
    assert "usage: python -m benchmarks" in out.out + out.err



@pytest.mark.slow
def test_simulate_benchmark_reports_the_peak_memory_of_its_own_cohort_process():
    """Before, the peak RSS came from this process's ``RUSAGE_CHILDREN``: an earlier, larger child (another
    benchmark's server) or this process's own RSS when it started the cohort was reported as the cohort's."""
    import subprocess
    import sys

    from benchmarks import bench_simulate

    subprocess.run([sys.executable, "-c", "import numpy as np; np.ones(2**27)"], check=True)  # 1 GiB touched
    ballast = np.ones(2**27)  # and 1 GiB here
    wall, cpu, rss = bench_simulate._cohort(1, 1.0)
    assert ballast[-1] == 1 and wall > 0 and cpu > 0
    assert 50 < rss < 700, rss
    with pytest.raises(RuntimeError, match="minutes: expected 1 to 120"):
        bench_simulate._cohort(1, 0.5)


_CHATTY_SERVER = """
import http.server, sys
sys.stderr.write("traceback " * 20_000); sys.stderr.flush()  # 200 kB, as many 500 tracebacks are
if sys.argv[2] == "exit":
    sys.exit("startup failed: no model")
class Handler(http.server.BaseHTTPRequestHandler):
    def do_GET(self):
        self.send_response(200); self.send_header("Content-Length", "0"); self.end_headers()
http.server.HTTPServer(("127.0.0.1", int(sys.argv[1])), Handler).serve_forever()
"""


def test_benchmark_servers_that_write_much_to_stderr_keep_serving():
    """Before, a server's stderr was a pipe that nobody read: past 64 KiB (the naive peer's tracebacks of its 500s
    under mixed traffic) the server stalled in its next write, and every later request timed out."""
    import httpx

    from benchmarks.bench_http import _free_port, _server

    port = _free_port()
    with _server(["-c", _CHATTY_SERVER, str(port), "serve"], port, "/", timeout_s=30) as (url, pid):
        assert httpx.get(url, timeout=5).status_code == 200
    port = _free_port()
    with pytest.raises(RuntimeError, match="startup failed: no model"):
        with _server(["-c", _CHATTY_SERVER, str(port), "exit"], port, "/", timeout_s=30):
            pass


def test_benchmark_ports_of_one_run_are_distinct():
    """Before, the two servers' ports came from two calls one after another, and the system can hand out the port
    it just freed again (2 in 30000 pairs here): both servers were then started on one port."""
    from benchmarks.bench_http import _free_ports

    # 200 sockets stay within common open-file limits; taken one after another, 200 ports held a repeat in 18 of
    # 20 tries here (500 in 20 of 20), so the old way fails this test about 9 times in 10
    ports = _free_ports(200)
    assert len(set(ports)) == 200


_SERVING_BENCHMARK = """
import sys, time
from benchmarks.bench_http import _free_port, _server
from benchmarks.common import main_for
def run(quick=False):
    port = _free_port()
    with _server(["-c", sys.argv[1], str(port), "serve"], port, "/", timeout_s=30) as (url, pid):
        print(pid, flush=True)
        time.sleep(60)
    return []
main_for(run, [])
"""


def test_a_terminated_benchmark_stops_the_servers_it_started():
    """Before, SIGTERM (``timeout``, a supervisor) ended a benchmark at once: its ``bci-brake serve`` and naive
    peer children went on serving, orphaned, and the temporary registry stayed on disk."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    if not Path("/proc/self/cmdline").exists():
        pytest.skip("needs /proc to tell the benchmark's server from a process that took its pid")
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    bench = subprocess.Popen([sys.executable, "-c", _SERVING_BENCHMARK, _CHATTY_SERVER], cwd=root, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    def serving(pid: int) -> bool:  # by its command line: a stopped server's pid may be another process's by now
        try:
            return b"serve_forever" in Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            return False

    server = None
    try:
        line = bench.stdout.readline()
        assert line.strip().isdigit(), f"the benchmark's server did not start (printed {line!r})"
        server = int(line)
        bench.terminate()
        status = bench.wait(30)
        left = serving(server)
    finally:
        bench.kill()  # no-op once it has exited
        if server is not None and serving(server):
            os.kill(server, signal.SIGKILL)  # an orphan left behind must not outlive the test
    assert not left and status == 128 + signal.SIGTERM
