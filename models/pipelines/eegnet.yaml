name: eegnet
description: >-
  braindecode EEGNet (F1=8, D=2; 0.5 s temporal kernels at the 100 Hz model rate) trained with class-weighted
  cross-entropy, AdamW and early stopping on a subject- or time-wise validation split; CPU, fixed seed.
citation: >-
  Lawhern, Solon, Waytowich, Gordon, Hung & Lance 2018, "EEGNet: a compact convolutional neural network for
  EEG-based brain-computer interfaces", J Neural Eng 15:056013.
steps:
  - name: EEGNet
    parameters: {F1: 8, D: 2, kernel_length: 50, drop_prob: 0.25}
training:
  max_epochs: 30
  patience: 5
  batch_size: 64
  lr: 0.001
  weight_decay: 0.0
  valid_fraction: 0.2
  valid_gap_s: 1.0
threshold: {method: far, far_per_min: 1.0}
# Each fold trains a network: three folds keep training on the default cohort to minutes on two cores.
inner_cv: {n_splits: 3}
