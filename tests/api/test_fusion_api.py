"""A model reading EEG and the leg EMG over REST and the stream: the EMG travels as one more named channel, a
request without it is a 422 (REST) or a 1008 close (stream) naming EMG, and the scores equal the bundle's."""

from __future__ import annotations

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from api import create_app
from bci_brake.bundle import load_model, save_to_registry
from tests.helpers import make_emg_recording

from .util import JSON

URL = "/v1/models/fusion/score"
STREAM = "/v1/models/fusion/stream"


@pytest.fixture(scope="module")
def fusion_setup(tmp_path_factory):
    import bci_brake as bb
    from bci_brake.training import training_data

    recs = [make_emg_recording(s, f"0{s + 1}") for s in range(3)]
    ws, drives = training_data(recs[:2], "fusion-eeg-emg")
    bundle = bb.train(ws, pipeline="fusion-eeg-emg", progress=False)
    root = tmp_path_factory.mktemp("fusion-registry")
    path = save_to_registry(bundle, root, "fusion")
    data = recs[2].channel_data(bundle.ch_names, bundle.aux_ch_names)[:, 2000:2800]  # 4 s, EEG + EMG, volts
    return root, load_model(path), data


@pytest.fixture(scope="module")
def fusion_client(fusion_setup):
    with TestClient(create_app(registry=fusion_setup[0])) as c:
        yield c


def body(X, names):
    return {"windows": (np.asarray(X) * 1e6).tolist(), "sfreq": 200, "ch_names": list(names), "units": "uV"}


def test_rest_scores_equal_the_bundle_and_card_lists_aux(fusion_client, fusion_setup):
    _, bundle, data = fusion_setup
    X = np.stack([data[:, e - 199 : e + 1] for e in (199, 400, 799)])
    names = bundle.input_ch_names
    order = np.random.default_rng(0).permutation(len(names))  # any order
    r = fusion_client.post(URL, content=orjson.dumps(body(X[:, order], [names[i] for i in order])), headers=JSON)
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(r.json()["p_brake"], bundle.predict_proba(np.round(X * 1e6, 12) * 1e-6),
                               rtol=0, atol=1e-12)
    card = fusion_client.get("/v1/models/fusion").json()
    assert card["aux_ch_names"] == ["EMG"] and card["signals"] == "eeg+emg"


def test_rest_without_emg_is_a_422_naming_it(fusion_client, fusion_setup):
    _, bundle, data = fusion_setup
    X = data[None, :-1, :200]
    r = fusion_client.post(URL, content=orjson.dumps(body(X, bundle.ch_names)), headers=JSON)
    assert r.status_code == 422
    assert "missing EMG" in r.text


def test_stream_scores_equal_the_bundle(fusion_client, fusion_setup):
    _, bundle, data = fusion_setup
    with fusion_client.websocket_connect(STREAM) as ws:
        ws.send_text(orjson.dumps({"sfreq": 200, "ch_names": bundle.input_ch_names, "step_s": 0.05, "units": "V",
                                   "dtype": "float64", "calibration_s": 0}).decode())
        ready = ws.receive_json()
        assert ready["type"] == "ready" and ready["ch_names"][-1] == "EMG"
        ws.send_bytes(np.ascontiguousarray(data).tobytes())
        ends = np.arange(bundle.n_times - 1, data.shape[1], 10)
        got = [ws.receive_json() for _ in ends]
    expected = [bundle.predict_proba(data[None, :, e - 199 : e + 1])[0] for e in ends]
    np.testing.assert_array_equal([g["p_brake"] for g in got], expected)


def test_stream_without_emg_closes_naming_it(fusion_client, fusion_setup):
    _, bundle, _ = fusion_setup
    with fusion_client.websocket_connect(STREAM) as ws:
        ws.send_text(orjson.dumps({"sfreq": 200, "ch_names": bundle.ch_names}).decode())
        error = ws.receive_json()
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert error["type"] == "error" and "missing EMG" in error["detail"]
    assert closed.value.code == 1008
