"""Samples a sender dropped in gaps its stamps show only within the jitter tolerance.

A live session places samples one after another unless their stamps jump by more than the tolerated jitter
(``stamp_jitter_s``, 20 ms: 4 samples at 200 Hz). A shorter dropout was taken for jitter, and every later sample sat
that many places early for good: ten 3-sample dropouts put the EEG 150 ms before its markers and frames. Jitter
comes and goes, while a dropout leaves every later stamp that much later than the line the earlier ones followed.
:class:`StampSteps` follows the stamps' residual against the placed samples and confirms a dropout once a stretch
of samples stays at least half a sample late throughout and a whole sample late at its median.
"""

from __future__ import annotations

import numpy as np

#: Samples late (against the line's level) that may begin a step, beyond the jitter seen: a step is a whole sample.
_RISE = 0.5
#: Samples a step must stand above the largest recent jitter.
_MARGIN = 0.25


class StampSteps:
    """Dropouts within the jitter tolerance, from the residual of stamps against the positions samples were given.

    Parameters
    ----------
    settle_n : int
        Samples a step must hold before it is confirmed (jitter lasts less).
    tau_n : int
        Samples over which the line's level follows a slow drift (a sender's rate a little off its nominal one)
        and the jitter seen is forgotten; the first ``tau_n // 5`` samples of a line set both.
    """

    def __init__(self, settle_n: int, tau_n: int):
        self.settle_n = max(int(settle_n), 2)
        self.tau_n = max(int(tau_n), 5 * self.settle_n)
        self.reset()

    def reset(self) -> None:
        """Start a new line at the next sample (the first one, after a restart or a gap the stamps showed)."""
        self.anchor: tuple[float, int] | None = None  # (stamp × rate, position) of the line's first sample
        self.level: float | None = None  # the residual of the line (samples)
        self.spread = 0.0  # the largest recent distance of the residual from the level (samples): the jitter
        self._warm: list[float] = []  # residuals before the level is set
        self._held = np.empty(0)  # residuals less the level of placed samples that may begin a step

    def step(self, u: np.ndarray, positions: np.ndarray) -> tuple[int, int]:
        """Where samples were lost among consecutive samples about to be placed.

        Parameters
        ----------
        u : ndarray, shape (n,)
            The samples' stamps times the stamp rate (samples per second of stamps).
        positions : ndarray of int, shape (n,)
            Their places on the sample grid if none was lost (consecutive).

        Returns
        -------
        j, k : int
            `k` >= 1 samples were lost before sample `j` of these (`j` = 0 also when the step began among
            samples placed before: they keep their places); the caller places ``[:j]``, loses `k`, and passes the
            rest, `k` places later. ``(n, 0)``: none confirmed.
        """
        n = len(u)
        if not n:
            return 0, 0
        if self.anchor is None:
            self.anchor = (float(u[0]), int(positions[0]))
        r = (u - self.anchor[0]) - (positions - self.anchor[1])
        m = 0  # samples of these that set the level
        if self.level is None:
            m = min(self.tau_n // 5 - len(self._warm), n)
            self._warm.extend(r[:m].tolist())
            if len(self._warm) < self.tau_n // 5:
                return n, 0
            warm = np.asarray(self._warm)
            self.level = float(np.median(warm))
            self.spread = float(np.max(np.abs(warm - self.level)))
            if m == n:
                return n, 0
        j, k = self._find(r[m:])
        return j + m, k

    def _find(self, r: np.ndarray) -> tuple[int, int]:
        """:meth:`step` on residuals `r` (n,) of a line whose level is set."""
        n = r.size
        held = self._held.size
        d = np.concatenate([self._held, r - self.level])
        late = d >= max(_RISE, self.spread + _MARGIN)
        # stretches of late samples, each from its first: one that holds settle_n samples and whose median is a
        # whole sample or more is a dropout
        edges = np.flatnonzero(np.diff(np.r_[False, late, False].astype(np.int8)))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= self.settle_n:
                k = int(np.rint(np.median(d[a : a + self.settle_n])))
                if k >= 1:
                    self._held = np.empty(0)
                    return max(a - held, 0), k
        tail = edges[-2] if edges.size and edges[-1] == d.size else d.size  # a stretch still open at the end
        self._held = d[tail:][-self.settle_n :]
        # jitter is what came and went: every sample but those of a stretch still open
        decay = np.exp(-n / self.tau_n)
        self.spread = max(self.spread * decay, float(np.max(np.abs(d[:tail]), initial=0.0)))
        # the level follows a slow drift, so a rate a little off never adds up to a step: over settle_n samples
        # it moves settle_n / tau_n of a step, too little to hide one
        self.level += (1.0 - decay) * float(np.median(d[held:]))
        return n, 0
