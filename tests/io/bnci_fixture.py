"""A small BNCI2016_002 file with the real files' layout, as h5py shows a MATLAB v7.3 save.

MATLAB v7.3 stores each variable as HDF5 with dimensions reversed (a MATLAB ``1 × n`` array is h5py ``(n, 1)``),
structs as groups, cell arrays as object references into ``#refs#``, char arrays as uint16 code units, and a
``MATLAB_class`` attribute on everything; the file starts with a 512-byte user block holding the MAT header.
"""

from __future__ import annotations

from datetime import datetime

import h5py
import numpy as np

#: The 59 EEG channels of BNCI2016_002 after Fp1 Fp2 AF3 AF4 (channel 6 onwards, ending with O2).
_EEG_TAIL = (
    "F7 F5 F3 F1 Fz F2 F4 F6 F8 FT7 FC5 FC3 FC1 FCz FC2 FC4 FC6 FT8 T7 C5 C3 C1 Cz C2 C4 C6 T8 "
    "TP7 CP5 CP3 CP1 CPz CP2 CP4 CP6 TP8 P9 P7 P5 P3 P1 Pz P2 P4 P6 P8 P10 PO7 PO3 POz PO4 PO8 O1 Oz O2"
).split()
CLAB = (
    ["EOGv", "Fp1", "Fp2", "AF3", "AF4", "EOGh", *_EEG_TAIL, "EMGf"]
    + ["lead_gas", "lead_brake", "dist_to_lead", "wheel_X", "wheel_Y", "gas", "brake"]
)
CLASS_NAMES = ("car_normal", "car_brake", "car_hold", "car_collision", "react_emg")
SFREQ = 200.0
#: Amplitude (µV) of the 10 Hz sine added to Cz, to check unit conversion.
CZ_SINE_UV = 20.0
#: Reaction times (s) after each lead-car braking: EMG onset, then pedal.
EMG_RT_S, PEDAL_RT_S = 0.5, 0.65


def _matlab_header() -> bytes:
    created = f"{datetime(2011, 1, 1):%a %b %d %H:%M:%S %Y}"
    text = f"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: {created} HDF5 schema 1.00 ."
    return text.encode("ascii").ljust(116, b" ") + b" " * 8 + b"\x00\x02" + b"IM"


def _class(obj, name: str):
    obj.attrs["MATLAB_class"] = np.bytes_(name)
    return obj


def _double(group, name: str, matlab_array):
    """Store a MATLAB matrix (given in MATLAB's orientation) the way v7.3 does: transposed."""
    data = np.atleast_2d(np.asarray(matlab_array, dtype=np.float64)).T
    return _class(group.create_dataset(name, data=data), "double")


def _cellstr(f, group, name: str, strings):
    """A MATLAB 1 × n cell of char rows: h5py (n, 1) object references to (len, 1) uint16 arrays."""
    refs = f.require_group("#refs#")
    out = []
    for s in strings:
        ds = refs.create_dataset(f"r{len(refs)}", data=np.frombuffer(s.encode("utf-16-le"), "<u2").reshape(-1, 1))
        _class(ds, "char").attrs["MATLAB_int_decode"] = np.int32(2)
        out.append(ds.ref)
    return _class(group.create_dataset(name, data=np.array(out, dtype=h5py.ref_dtype).reshape(-1, 1)), "cell")


def write_bnci_mat(path, n_samples: int = 8000, seed: int = 0, pedal_max: float = 1.0) -> dict:
    """Write a BNCI2016_002-style MATLAB v7.3 file and return what it holds.

    Parameters
    ----------
    path : str or Path
        Output ``.mat`` path.
    n_samples : int
        Samples per channel at 200 Hz (8000 = 40 s, 4 emergency brakings).
    seed : int
        Noise seed.
    pedal_max : float
        Full-scale value of the pedal and lead-brake channels (1 = already in [0, 1]).

    Returns
    -------
    truth : dict
        ``x_uv`` (69, n_samples) the stored samples (µV for biosignals), ``car_brake_s``, ``react_emg_s``,
        ``pedal_s``, ``collision_s``, ``car_normal_s`` marker/press times in seconds, ``rt_ms`` per car_brake.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n_samples) / SFREQ
    x = np.zeros((len(CLAB), n_samples))
    x[:62] = rng.normal(0.0, 10.0, (62, n_samples))  # EOG, EEG, EMG in µV
    x[CLAB.index("Cz")] += CZ_SINE_UV * np.sin(2 * np.pi * 10 * t)
    car_brake = np.arange(5.0, t[-1] - 3.0, 9.0)
    pedal = car_brake + PEDAL_RT_S
    brake = np.zeros(n_samples)
    lead_brake = np.zeros(n_samples)
    for c, p in zip(car_brake, pedal):
        brake[(t >= p) & (t < p + 1.0)] = pedal_max
        lead_brake[(t >= c) & (t < c + 1.5)] = pedal_max
    x[CLAB.index("brake")] = brake
    x[CLAB.index("lead_brake")] = lead_brake
    x[CLAB.index("gas")] = pedal_max * (brake == 0) * 0.6
    x[CLAB.index("dist_to_lead")] = 20 + rng.normal(0, 1, n_samples)
    x[CLAB.index("EMGf")] += sum(200.0 * ((t >= c + EMG_RT_S) & (t < c + EMG_RT_S + 0.3)) for c in car_brake)

    react = car_brake + EMG_RT_S
    collision = car_brake[:1] + 1.2
    normal = car_brake + 3.0
    times = np.concatenate([normal, car_brake, car_brake + 2.0, collision, react])
    cls = np.repeat(np.arange(5), [normal.size, car_brake.size, car_brake.size, collision.size, react.size])
    order = np.argsort(times, kind="stable")
    times, cls = times[order], cls[order]
    y = np.zeros((5, times.size))  # MATLAB orientation: classes × events
    y[cls, np.arange(times.size)] = 1
    rt_ms = np.where(cls == 1, PEDAL_RT_S * 1000, np.nan)

    with h5py.File(path, "w", userblock_size=512) as f:
        cnt = _class(f.create_group("cnt"), "struct")
        _cellstr(f, cnt, "clab", CLAB)
        _double(cnt, "fs", [[SFREQ]])
        _double(cnt, "x", x.T)  # MATLAB holds cnt.x as n_samples × n_channels
        mrk = _class(f.create_group("mrk"), "struct")
        _double(mrk, "time", (times * 1000)[np.newaxis])
        _double(mrk, "y", y)
        _cellstr(f, mrk, "className", CLASS_NAMES)
        event = _class(mrk.create_group("event"), "struct")
        _double(event, "react", rt_ms[:, np.newaxis])
        mnt = _class(f.create_group("mnt"), "struct")
        _cellstr(f, mnt, "clab", CLAB)
        _double(mnt, "x", rng.uniform(-1, 1, (len(CLAB), 1)))
        _double(mnt, "y", rng.uniform(-1, 1, (len(CLAB), 1)))
        _double(mnt, "pos_3d", rng.uniform(-1, 1, (3, len(CLAB))))
    with open(path, "r+b") as f:
        f.write(_matlab_header())
    return {
        "x_uv": x,
        "car_brake_s": car_brake,
        "react_emg_s": react,
        "pedal_s": pedal,
        "collision_s": collision,
        "car_normal_s": normal,
        "rt_ms": rt_ms[cls == 1],
    }
