name: eeginception
description: >-
  braindecode EEGInceptionERP (inception branches of 0.5, 0.25 and 0.125 s) on windows decimated to 50 Hz, trained
  with class-weighted cross-entropy, AdamW and early stopping on a subject- or time-wise validation split; CPU
  or CUDA (--device), fixed seed.
citation: >-
  Santamaria-Vazquez, Martinez-Cagigal, Vaquerizo-Villar & Hornero 2020, "EEG-Inception: A Novel Deep
  Convolutional Neural Network for Assistive ERP-based Brain-Computer Interfaces", IEEE TNSRE 28:2773.
# 50 Hz keeps the whole 0.5-15 Hz band below Nyquist and makes training four times cheaper than 100 Hz on CPU.
preprocessing: {model_sfreq: 50.0}
steps:
  # Four poolings by 2 reduce the 30 input samples to one.
  - name: EEGInceptionERP
    parameters: {n_filters: 8, drop_prob: 0.5, scales_samples_s: [0.5, 0.25, 0.125], pooling_sizes: [2, 2, 2, 2]}
training:
  max_epochs: 20
  patience: 4
  batch_size: 128
  lr: 0.002
  weight_decay: 0.0
  valid_fraction: 0.2
  valid_gap_s: 1.0
threshold: {method: far, far_per_min: 1.0}
inner_cv: {n_splits: 3}
