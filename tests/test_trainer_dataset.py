"""The trainer's frame dataset and the human-brake loss L_hb."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from bci_brake.trainer_dataset import FrameLabelDataset, human_brake_loss
from bci_brake.validation import ValidationError


def _labels(n: int = 40, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 1, n)
    quality = rng.choice(["ok", "ok", "ok", "artifact", "insufficient_context", "outside_recording"], n)
    p[np.isin(quality, ["insufficient_context", "outside_recording"])] = np.nan
    return pd.DataFrame(
        {
            "subject": "01", "session": "", "run": "", "frame": np.arange(n, dtype=np.int64),
            "t_sim": np.arange(n) / 20, "t_eeg": np.arange(n) / 20 + 1.0, "p_eeg": p,
            "i_eeg": np.where(np.isfinite(p), p >= 0.5, 0).astype(np.int8),
            "i_brake": (rng.uniform(size=n) < 0.3).astype(np.int8), "quality": quality, "model": "m@1",
        }
    )  # fmt: skip


def _hand_bce(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    s = torch.sigmoid(x.double())
    return -(t.double() * torch.log(s) + (1 - t.double()) * torch.log(1 - s))


def _batch(ds: FrameLabelDataset) -> dict:
    return next(iter(torch.utils.data.DataLoader(ds, batch_size=len(ds))))


def test_dataset_items_and_valid_mask():
    df = _labels()
    ds = FrameLabelDataset(df)
    assert len(ds) == len(df)
    item = ds[3]
    assert set(item) == {"recording", "frame", "i_eeg", "i_brake", "p_eeg", "target_eeg", "valid_eeg"}
    assert item["frame"].dtype == item["recording"].dtype == torch.int64 and item["valid_eeg"].dtype == torch.bool
    batch = _batch(ds)
    expect_valid = (df["quality"] == "ok").to_numpy() & np.isfinite(df["p_eeg"].to_numpy())
    np.testing.assert_array_equal(batch["valid_eeg"].numpy(), expect_valid)
    np.testing.assert_allclose(batch["p_eeg"].numpy(), np.nan_to_num(df["p_eeg"].to_numpy()), rtol=1e-6)
    assert torch.isfinite(batch["p_eeg"]).all()
    np.testing.assert_array_equal(batch["i_brake"].numpy(), df["i_brake"].to_numpy())
    np.testing.assert_array_equal(batch["target_eeg"].numpy(), batch["p_eeg"].numpy())  # soft by default
    hard = _batch(FrameLabelDataset(df, soft=False))
    np.testing.assert_array_equal(hard["target_eeg"].numpy(), df["i_eeg"].to_numpy())


def test_items_name_their_recording_since_frame_numbers_restart_in_each():
    one = _labels()
    two = pd.concat([one, one.assign(subject="02"), one.assign(subject="02", run="2")], ignore_index=True)
    ds = FrameLabelDataset(two)
    assert ds.recordings == [(str(one["subject"].iloc[0]), "", ""), ("02", "", ""), ("02", "", "2")]
    np.testing.assert_array_equal(ds.recording.numpy(), np.repeat([0, 1, 2], len(one)))
    assert (ds[len(one)]["recording"], ds[len(one)]["frame"]) == (1, ds[0]["frame"])
    bare = FrameLabelDataset(one.drop(columns=["subject", "session", "run"], errors="ignore"))
    assert bare.recordings == [("", "", "")] and (bare.recording == 0).all()


def test_dataset_reads_parquet_and_csv(tmp_path):
    df = _labels()
    df.to_parquet(tmp_path / "l.parquet")
    df.to_csv(tmp_path / "l.csv", index=False)
    a = _batch(FrameLabelDataset(tmp_path / "l.parquet"))
    b = _batch(FrameLabelDataset(str(tmp_path / "l.csv")))
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_dataset_refuses_missing_columns():
    with pytest.raises(ValidationError, match="missing quality"):
        FrameLabelDataset(_labels().drop(columns="quality"))


@pytest.mark.parametrize("soft", [False, True])
def test_loss_equals_hand_computation(soft):
    ds = FrameLabelDataset(_labels(64, seed=1))
    batch = _batch(ds)
    g = torch.Generator().manual_seed(0)
    eeg = torch.randn(len(ds), generator=g)
    brake = torch.randn(len(ds), generator=g)
    loss = human_brake_loss(eeg, brake, batch, lambda_eeg=0.7, lambda_brake=1.3, soft=soft)
    v = batch["valid_eeg"]
    target = batch["p_eeg"] if soft else batch["i_eeg"]
    hand = 0.7 * _hand_bce(eeg[v], target[v]).mean() + 1.3 * _hand_bce(brake, batch["i_brake"]).mean()
    assert 0 < v.sum() < len(ds)
    torch.testing.assert_close(loss.double(), hand, rtol=1e-6, atol=1e-7)


def test_loss_soft_default_follows_dataset():
    df = _labels(32, seed=2)
    eeg, brake = torch.linspace(-2, 2, 32), torch.zeros(32)
    hard = human_brake_loss(eeg, brake, _batch(FrameLabelDataset(df, soft=False)))
    soft = human_brake_loss(eeg, brake, _batch(FrameLabelDataset(df)))
    assert not torch.isclose(hard, soft)
    torch.testing.assert_close(hard, human_brake_loss(eeg, brake, _batch(FrameLabelDataset(df)), soft=False))


def test_invalid_frames_are_masked_and_gradients_flow():
    batch = _batch(FrameLabelDataset(_labels(50, seed=3)))
    v = batch["valid_eeg"]
    eeg = torch.randn(50, requires_grad=True)
    brake = torch.randn(50, requires_grad=True)
    loss = human_brake_loss(eeg, brake, batch)
    # garbage (even NaN) on invalid frames changes nothing
    eeg2 = eeg.detach().clone()
    eeg2[~v] = float("nan")
    eeg2.requires_grad_(True)
    loss2 = human_brake_loss(eeg2, brake, batch)
    torch.testing.assert_close(loss, loss2)
    loss2.backward()
    assert torch.isfinite(eeg2.grad).all()
    assert (eeg2.grad[~v] == 0).all() and (eeg2.grad[v] != 0).all()
    assert (brake.grad != 0).all()


def test_no_valid_frame_leaves_only_the_brake_term():
    df = _labels(20)
    df["quality"] = "outside_recording"
    df["p_eeg"] = np.nan
    batch = _batch(FrameLabelDataset(df))
    eeg = torch.randn(20, requires_grad=True)
    brake = torch.randn(20)
    loss = human_brake_loss(eeg, brake, batch, lambda_eeg=5.0, lambda_brake=2.0)
    torch.testing.assert_close(loss.double(), 2.0 * _hand_bce(brake, batch["i_brake"]).mean(), rtol=1e-6, atol=1e-7)
    loss.backward()
    assert (eeg.grad == 0).all()


def test_loss_refuses_mismatched_shapes():
    batch = _batch(FrameLabelDataset(_labels(10)))
    with pytest.raises(ValidationError, match="eeg_logits: expected shape"):
        human_brake_loss(torch.zeros(10, 1), torch.zeros(10), batch)
    # a mask of one frame broadcast over the batch and counted every valid frame ten times
    with pytest.raises(ValidationError, match=r"labels valid_eeg: expected shape \(10,\) like eeg_logits, got \(1,\)"):
        human_brake_loss(torch.zeros(10), torch.zeros(10), {**batch, "valid_eeg": batch["valid_eeg"][:1]})


def test_a_scheduled_tensor_weight_is_a_weight():
    batch = _batch(FrameLabelDataset(_labels(10)))
    z = torch.zeros(10)
    torch.testing.assert_close(human_brake_loss(z, z, batch, lambda_eeg=torch.tensor(0.5)),
                               human_brake_loss(z, z, batch, lambda_eeg=0.5))


def test_soft_is_a_flag():
    with pytest.raises(ValidationError, match="soft: expected True or False, got 'no'"):
        FrameLabelDataset(_labels(10), soft="no")
    z = torch.zeros(10)
    with pytest.raises(ValidationError, match="soft: expected True or False, got 'False'"):  # was true: p_eeg
        human_brake_loss(z, z, _batch(FrameLabelDataset(_labels(10))), soft="False")


@pytest.mark.parametrize(("args", "kwargs", "message"), [
    ((np.zeros(10), torch.zeros(10)), {}, "eeg_logits: expected a torch.Tensor, got ndarray"),
    ((torch.zeros(10), [0.0] * 10), {}, "brake_logits: expected a torch.Tensor, got list"),
    # torch's own NotImplementedError ("log_sigmoid_cpu" not implemented for 'Long'), naming neither argument
    ((torch.zeros(10, dtype=torch.int64), torch.zeros(10)), {}, "eeg_logits: expected a floating-point tensor of "
                                                                "logits, got torch.int64"),
    ((torch.zeros(10), torch.zeros(10, dtype=torch.bool)), {}, "brake_logits: expected a floating-point tensor of "
                                                               "logits, got torch.bool"),
    ((torch.zeros(10), torch.zeros(10)), {"lambda_eeg": -1.0}, "lambda_eeg: expected a finite weight >= 0, got -1.0"),
    ((torch.zeros(10), torch.zeros(10)), {"lambda_brake": float("nan")}, "lambda_brake: expected a finite weight"),
    ((torch.zeros(10), torch.zeros(10)), {"lambda_eeg": "2"}, "lambda_eeg: expected a finite weight >= 0, got '2'"),
    ((torch.zeros(10), torch.zeros(10)), {"drop": "valid_eeg"}, "labels: expected target_eeg, valid_eeg and "
                                                                 "i_brake, got missing valid_eeg"),
    ((torch.zeros(10), torch.zeros(10)), {"soft": True, "drop": "p_eeg"}, "labels: expected p_eeg, valid_eeg"),
])
def test_loss_refuses_bad_arguments(args, kwargs, message):
    batch = _batch(FrameLabelDataset(_labels(10)))
    drop = kwargs.pop("drop", None)
    labels = {k: v for k, v in batch.items() if k != drop}
    with pytest.raises(ValidationError, match=message):
        human_brake_loss(*args, labels, **kwargs)
    with pytest.raises(ValidationError, match="labels: expected a batch of FrameLabelDataset items"):
        human_brake_loss(torch.zeros(10), torch.zeros(10), [batch])



@pytest.mark.parametrize("key", ["target_eeg", "valid_eeg", "i_brake"])
def test_loss_refuses_labels_that_are_not_tensors(key):
    batch = _batch(FrameLabelDataset(_labels(10)))
    for value, kind in ((batch[key].numpy(), "ndarray"), (batch[key].tolist(), "list")):
        with pytest.raises(ValidationError, match=f"labels {key}: expected a torch.Tensor, got {kind}"):
            human_brake_loss(torch.zeros(10), torch.zeros(10), {**batch, key: value})


@pytest.mark.parametrize(("key", "soft"), [("target_eeg", None), ("p_eeg", True), ("i_eeg", False),
                                           ("i_brake", None), ("valid_eeg", None)])
def test_loss_refuses_complex_labels_and_converts_integer_ones(key, soft):
    batch = _batch(FrameLabelDataset(_labels(10), soft=soft is not False))
    z = torch.linspace(-1, 1, 10)
    # the imaginary part was dropped with torch's warning only (once per process); valid_eeg became "nonzero"
    with pytest.raises(ValidationError, match=f"labels {key}: expected a real tensor \\(floats, integers or "
                                              f"booleans\\), got torch.complex64"):
        human_brake_loss(z, -z, {**batch, key: batch[key].to(torch.complex64) + 1j}, soft=soft)
    if key in ("i_eeg", "i_brake", "valid_eeg"):  # 0/1 labels as integers or booleans give the same loss
        for dtype in (torch.int64, torch.uint8, torch.bool):
            torch.testing.assert_close(human_brake_loss(z, -z, {**batch, key: batch[key].to(dtype)}, soft=soft),
                                       human_brake_loss(z, -z, batch, soft=soft))


_TABLE = {"frame": [0, 1, 2, 3], "p_eeg": [0.1, np.nan, 0.9, 0.5], "i_eeg": [0, 0, 1, 0], "i_brake": [0, 0, 1, 1],
          "quality": ["ok", "outside_recording", "ok", "artifact"]}


@pytest.mark.parametrize(("change", "message"), [
    ({"i_brake": [0, np.nan, 1, 1]}, r"i_brake: expected 0/1, got nan at row 1 \(1 rows like it\)"),
    ({"i_brake": [0, 0, 2, 1]}, "i_brake: expected 0/1, got 2 at row 2"),
    ({"i_eeg": [0, 0, np.nan, 0]}, r"i_eeg: expected 0/1 \(NaN only where p_eeg is not valid\), got nan at row 2"),
    ({"p_eeg": [10, np.nan, 90, 50]}, r"p_eeg: expected probabilities in \[0, 1\], got 10 at row 0 \(3 rows"),
    ({"i_eeg": [0, 0, 1, 3]}, "i_eeg: expected 0/1 .*got 3 at row 3"),
    ({"frame": [0, np.nan, 2, 3]}, "frame: expected integer frame numbers, got nan at row 1"),
    # named as "got 1" and "got 1.728e+06": values that look in range or whole
    ({"p_eeg": [0.1, np.nan, 1.0000001, 0.5]}, r"p_eeg: expected probabilities in \[0, 1\], got 1.0000001 at row 2"),
    ({"frame": [0, 1, 1_728_000.5, 3]}, "frame: expected integer frame numbers, got 1728000.5 at row 2"),
    ({"i_brake": ["no", "no", "yes", "yes"]}, "i_brake: expected numbers, got"),
    # every frame was masked: the EEG term trained nothing, without a word
    ({"quality": ["OK", "OK", "OK", "artifact"]}, "quality: expected one of ok, artifact, insufficient_context, "
                                                  r"outside_recording, got 'OK' at row 0 \(3 rows like it\)"),
    ({"quality": ["ok", None, "ok", "artifact"]}, "quality: expected one of .*, got nan at row 1"),
])
def test_tables_from_other_tools_are_checked_before_they_reach_the_loss(change, message):
    import pandas as pd

    from bci_brake.validation import ValidationError

    with pytest.raises(ValidationError, match=message):
        FrameLabelDataset(pd.DataFrame({**_TABLE, **change}))


def test_an_i_eeg_missing_where_the_eeg_label_is_invalid_is_masked_not_refused():
    import pandas as pd

    ds = FrameLabelDataset(pd.DataFrame({**_TABLE, "i_eeg": [0, np.nan, 1, np.nan]}), soft=False)
    assert ds.valid_eeg.tolist() == [True, False, True, False] and ds.i_eeg.tolist() == [0.0, 0.0, 1.0, 0.0]


def test_a_column_twice_is_refused_by_name():
    import pandas as pd

    from bci_brake.validation import ValidationError

    df = pd.DataFrame(_TABLE)
    with pytest.raises(ValidationError, match="labels: expected each column once, got frame more than once"):
        FrameLabelDataset(pd.concat([df, df[["frame"]]], axis=1))  # every item's frame was a pair
    keyed = df.assign(subject="01")
    with pytest.raises(ValidationError, match="labels: expected each column once, got subject more than once"):
        FrameLabelDataset(pd.concat([keyed, keyed[["subject"]]], axis=1))  # a pandas error, not a message


def test_a_frame_labelled_twice_is_refused():
    one = _labels(10)
    # two runs (or models) of one recording stacked served every frame twice, with targets that may disagree
    with pytest.raises(ValidationError, match="labels: expected one row per frame of each recording, got frame 0 "
                                              r"of subject '01' session '' run '' more than once \(10 rows like it\)"):
        FrameLabelDataset(pd.concat([one, one.assign(model="m@2")], ignore_index=True))
    assert len(FrameLabelDataset(pd.concat([one, one.assign(subject="02")], ignore_index=True))) == 20


def test_a_batch_of_no_frame_gives_zero_not_nan():
    batch = {k: v[:0] for k, v in _batch(FrameLabelDataset(_labels(10))).items()}
    eeg, brake = torch.zeros(0, requires_grad=True), torch.zeros(0, requires_grad=True)
    loss = human_brake_loss(eeg, brake, batch)  # the brake term's mean over no frame was NaN
    assert loss.item() == 0.0
    loss.backward()
    assert eeg.grad.shape == brake.grad.shape == (0,)


def test_a_large_float16_batch_gives_the_mean_not_inf():
    n = 100_000  # e.g. 256 sequences of 400 frames
    batch = {"target_eeg": torch.full((n,), 0.02), "valid_eeg": torch.ones(n, dtype=torch.bool),
             "i_brake": torch.zeros(n)}
    logits = torch.zeros(n, dtype=torch.float16, requires_grad=True)
    loss = human_brake_loss(logits, logits, batch, lambda_eeg=1.0, lambda_brake=0.0)  # the EEG sum was inf
    assert loss.dtype == torch.float16 and loss.item() == pytest.approx(np.log(2), rel=1e-3)
    loss.backward()
    assert torch.isfinite(logits.grad).all()


def test_an_artifact_frame_keeps_its_decision_and_is_masked():
    # `label` keeps an artifact window's score and decision, so its i_eeg may be 1: only valid_eeg tells
    ds = FrameLabelDataset(pd.DataFrame({**_TABLE, "i_eeg": [0, 0, 1, 1]}), soft=False)
    assert ds.i_eeg.tolist() == [0.0, 0.0, 1.0, 1.0] and ds.valid_eeg.tolist() == [True, False, True, False]
    batch = _batch(ds)
    eeg = torch.tensor([0.0, 0.0, 0.0, -50.0])  # confidently wrong on the artifact frame: no cost
    torch.testing.assert_close(human_brake_loss(eeg, torch.zeros(4), batch, lambda_brake=0.0),
                               torch.tensor(np.log(2), dtype=torch.float32))


def test_a_frame_labelled_twice_is_named_by_its_number():
    # a simulator's global frame counter passes a million: the message named "frame 1.728e+06", not the frame
    one = _labels(10).assign(frame=lambda d: d["frame"] + 1_728_000)
    with pytest.raises(ValidationError, match="got frame 1728003 of subject '01'"):
        FrameLabelDataset(pd.concat([one, one.iloc[3:4]], ignore_index=True))
