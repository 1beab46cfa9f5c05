"""ERP and topomap figures (matplotlib). Figures only: zero-phase filtering is acceptable for what feeds them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .channels import pick_indices


def erp_figure(data_by_condition: Mapping[str, np.ndarray], times_s: np.ndarray, ch_names: Sequence[str],
               picks: Sequence[str] = ("Pz", "Cz", "Oz"), title: str | None = None):
    """Grand-average ERPs per condition with a shaded standard error, one panel per channel.

    Parameters
    ----------
    data_by_condition : mapping of str to ndarray, shape (n_epochs, n_channels, n_times)
        Epochs (or per-subject averages, for a SEM across subjects) in volts, per condition name.
    times_s : ndarray, shape (n_times,)
        Time of each sample relative to the event (s).
    ch_names : sequence of str, length n_channels
        Channel names of the second axis.
    picks : sequence of str
        Channels to plot, one panel each.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        Amplitudes in µV; positive up; the event at t = 0 marked.
    """
    import matplotlib.pyplot as plt

    idx = pick_indices(ch_names, picks, what="erp_figure")
    times_ms = np.asarray(times_s) * 1e3
    fig, axes = plt.subplots(1, len(picks), figsize=(4.2 * len(picks), 3.4), sharey=True, squeeze=False)
    for ax, ch, i in zip(axes[0], picks, idx):
        for name, data in data_by_condition.items():
            x = np.asarray(data)[:, i] * 1e6
            mean = x.mean(axis=0)
            sem = x.std(axis=0, ddof=1) / np.sqrt(len(x)) if len(x) > 1 else np.zeros_like(mean)
            (line,) = ax.plot(times_ms, mean, lw=1.6, label=f"{name} (n={len(x)})")
            ax.fill_between(times_ms, mean - sem, mean + sem, color=line.get_color(), alpha=0.25, lw=0)
        ax.axvline(0, color="k", lw=0.8)
        ax.axhline(0, color="k", lw=0.5, alpha=0.5)
        ax.set_title(ch)
        ax.set_xlabel("time (ms)")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("amplitude (µV)")
    axes[0, -1].legend(fontsize=8, loc="upper left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def topomap_figure(evoked_uv: np.ndarray, info_or_ch_names, times_s: Sequence[float] | None = None,
                   title: str | None = None, vlim_uv: tuple[float, float] | None = None):
    """Scalp maps of one or more time points on the standard 10-05 positions.

    Parameters
    ----------
    evoked_uv : ndarray, shape (n_channels,) or (n_channels, n_maps)
        Amplitudes in µV.
    info_or_ch_names : mne.Info or sequence of str
        Channel info with positions, or EEG channel names (positions taken from ``standard_1005``).
    times_s : sequence of float, length n_maps, optional
        Time of each map, used in the panel titles (s).
    title : str, optional
        Figure title.
    vlim_uv : (float, float), optional
        Colour limits in µV; symmetric around 0 at the largest absolute value by default.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt
    import mne

    data = np.asarray(evoked_uv, dtype=float)
    data = data[:, None] if data.ndim == 1 else data
    info = info_or_ch_names
    if not isinstance(info, mne.Info):
        info = mne.create_info(list(info_or_ch_names), 100.0, "eeg")
        info.set_montage("standard_1005", verbose="error")
    if vlim_uv is None:
        peak = float(np.max(np.abs(data))) or 1.0
        vlim_uv = (-peak, peak)
    n_maps = data.shape[1]
    fig, axes = plt.subplots(1, n_maps, figsize=(3.2 * n_maps + 0.8, 3.4), squeeze=False)
    for k, ax in enumerate(axes[0]):
        im, _ = mne.viz.plot_topomap(data[:, k], info, axes=ax, show=False, vlim=vlim_uv, cmap="RdBu_r",
                                     contours=6)  # fmt: skip
        if times_s is not None:
            ax.set_title(f"{times_s[k] * 1e3:.0f} ms")
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, label="µV")
    if title:
        fig.suptitle(title)
    return fig
