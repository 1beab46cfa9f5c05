name: eegnet
description: >-
  braindecode EEGNet (F1=8, D=2) on windows decimated to 50 Hz, trained with class-weighted cross-entropy, AdamW
  and early stopping on a subject- or time-wise validation split; CPU or CUDA (--device), fixed seed.
citation: >-
  Lawhern, Solon, Waytowich, Gordon, Hung & Lance 2018, "EEGNet: a compact convolutional neural network for
  EEG-based brain-computer interfaces", J Neural Eng 15:056013.
# 50 Hz keeps the whole 0.5-15 Hz band below Nyquist and makes training four times cheaper than 100 Hz on CPU.
preprocessing: {model_sfreq: 50.0}
steps:
  # Kernels and pools in seconds as in the paper at 128 Hz: 0.5 s temporal kernel, 0.16 s separable kernel,
  # pooling by 2 then 4 for 30 input samples.
  - name: EEGNet
    parameters: {F1: 8, D: 2, kernel_length: 25, depthwise_kernel_length: 8, pool1_kernel_size: 2,
                 pool2_kernel_size: 4, drop_prob: 0.25}
training:
  max_epochs: 20
  patience: 4
  batch_size: 128
  lr: 0.002
  weight_decay: 0.0
  valid_fraction: 0.2
  valid_gap_s: 1.0
threshold: {method: far, far_per_min: 1.0}
# Each fold trains a network: three folds keep training on the default cohort to minutes on two cores.
inner_cv: {n_splits: 3}
