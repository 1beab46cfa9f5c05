name: emg-envelope
description: >-
  Leg EMG alone (Haufe et al. 2011's EMG detector): the causal envelope of the right-leg EMG (20 Hz high-pass,
  full-wave rectification, 10 Hz low-pass, 100 Hz), log10 of its mean in 5 intervals of 20 ms in the last 100 ms
  before the scored instant, shrinkage LDA with equal priors. Targets run up to the pedal press (the leg moves
  50-100 ms before it), so the detector is movement onset, not brain intention.
citation: >-
  Haufe, Treder, Gugler, Sagebaum, Curio & Blankertz 2011, "EEG potentials predict upcoming emergency brakings
  during simulated driving", J Neural Eng 8:056001 (EMG of the right tibialis anterior as a detector beside EEG
  and the pedal); Haufe et al. 2014, J Neural Eng 11:056011 (the same in a real car).
aux_ch_names: [EMG]
eeg_channels: none
steps:
  - name: EEGEMGFeatures
    parameters: {eeg_intervals: 0, emg_intervals: 5, emg_s: 0.1}
  - name: LinearDiscriminantAnalysis
    parameters: {solver: lsqr, shrinkage: auto, priors: [0.5, 0.5]}
# targets every 50 ms from 0.30 s after the stimulus up to the pedal press (Haufe's EMG and EEG+EMG classifiers
# used the time up to the pedal); non-targets as for EEG (normal driving, lead vehicle slowing, self-paced brakes)
windows:
  offsets_s: [0.30, 0.35, 0.40, 0.45, 0.50, 0.55, 0.60, 0.65, 0.70, 0.75, 0.80, 0.85, 0.90]
  labels: {target_end: pedal}
calibration: none
threshold: {method: far, far_per_min: 1.0}
inner_cv: {n_splits: 5}
