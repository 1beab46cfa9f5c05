name: fusion-eeg-emg
description: >-
  EEG + leg EMG (Haufe et al. 2011), fused at the score level: a shrinkage LDA of the lda-haufe EEG features (mean
  amplitude of every channel in 12 intervals of 50 ms of the 0.6 s window, causal 0.5-15 Hz band-pass, 100 Hz)
  gives one EEG score, which a class-balanced logistic regression combines with the EMG envelope features of
  emg-envelope (log10 mean envelope in 5 intervals of 20 ms in the last 100 ms). The combiner learns on
  out-of-fold EEG scores of held-out training subjects. Measured against one joint shrinkage LDA over all 725
  features (Haufe's own design), which on the simulated cohort let the EEG features drown the EMG's (see the
  README). Targets run up to the pedal press, so the scores read the leg's movement as well as the brain: not
  brain intention alone.
citation: >-
  Haufe, Treder, Gugler, Sagebaum, Curio & Blankertz 2011, "EEG potentials predict upcoming emergency brakings
  during simulated driving", J Neural Eng 8:056001 (EEG+EMG detected emergency braking 130 ms before the pedal);
  Blankertz et al. 2011, NeuroImage 56:814 (shrinkage LDA on ERP interval features); Wolpert 1992, "Stacked
  generalization", Neural Networks 5:241.
aux_ch_names: [EMG]
steps:
  - name: StackedEEGEMG
    parameters: {eeg_intervals: 12, emg_intervals: 5, emg_s: 0.1, n_splits: 5, C: 1.0}
windows:
  offsets_s: [0.30, 0.35, 0.40, 0.45, 0.50, 0.55, 0.60, 0.65, 0.70, 0.75, 0.80, 0.85, 0.90]
  labels: {target_end: pedal}
calibration: none
threshold: {method: far, far_per_min: 1.0}
inner_cv: {n_splits: 5}
