"""bci_brake.streaming: a stream scored in chunks equals the bundle on the same raw windows, whatever the chunking."""

from __future__ import annotations

import numpy as np
import pytest

from bci_brake.streaming import StreamScorer
from bci_brake.validation import ValidationError


@pytest.fixture(scope="module")
def stream(synthetic_recordings, synthetic_riemann):
    return synthetic_recordings[0].eeg_data(synthetic_riemann.ch_names)[:, :1500]


def _run(bundle, data, chunks, step):
    scorer = StreamScorer(bundle, step)
    out, pos = [], 0
    for n in chunks:
        out += scorer.score(*scorer.push(data[:, pos : pos + n]))
        pos += n
    return out


def test_chunked_stream_equals_score_of_the_cut_windows(synthetic_riemann, stream):
    bundle, step = synthetic_riemann, 10
    whole = _run(bundle, stream, [stream.shape[1]], step)
    rng = np.random.default_rng(0)
    sizes = rng.integers(1, 120, 200)
    sizes = sizes[np.cumsum(sizes) <= stream.shape[1]]
    pieces = _run(bundle, stream, [*sizes, stream.shape[1] - int(sizes.sum())], step)
    assert whole == pieces  # bit for bit, whatever the chunking
    ends = np.arange(bundle.n_times - 1, stream.shape[1], step)
    assert [s.sample for s in whole] == ends.tolist()
    X = np.stack([stream[:, e - bundle.n_times + 1 : e + 1] for e in ends])
    ref = bundle.score(X)
    np.testing.assert_array_equal([s.p_brake for s in whole], [bundle.score(x[None]).p_brake[0] for x in X])
    np.testing.assert_allclose([s.p_brake for s in whole], ref.p_brake, rtol=0, atol=1e-12)
    assert [s.quality for s in whole] == ref.quality.tolist()


def test_bad_chunks_are_refused_before_they_enter_the_buffer(synthetic_riemann, stream):
    scorer = StreamScorer(synthetic_riemann, 10)
    bad = stream[:, :50].copy()
    bad[3, 7] = np.nan
    with pytest.raises(ValidationError, match="chunk: expected finite values"):
        scorer.push(bad)
    with pytest.raises(ValidationError, match=r"chunk: expected shape \(60, n_samples\)"):
        scorer.push(stream[:59, :50])
    assert scorer.received == 0 and not scorer.buffer.any()
    with pytest.raises(ValidationError, match="step: expected at least one sample"):
        StreamScorer(synthetic_riemann, 0)
