name: eegnet-ea
description: >-
  eegnet with Euclidean alignment: each driver's preprocessed windows are whitened by the inverse square root of
  that driver's mean spatial covariance before the network (training drivers with their own windows, a new driver
  with its first unlabelled seconds: label --calibration-s, ModelBundle.calibrate or set_reference).
citation: >-
  He & Wu 2020, "Transfer learning for brain-computer interfaces: a Euclidean space data alignment approach",
  IEEE Trans Biomed Eng 67:399-410. Lawhern et al. 2018, J Neural Eng 15:056013 (EEGNet).
preprocessing: {model_sfreq: 50.0}
steps:
  - name: EEGNet
    parameters: {F1: 8, D: 2, kernel_length: 25, depthwise_kernel_length: 8, pool1_kernel_size: 2,
                 pool2_kernel_size: 4, drop_prob: 0.25}
recentering: unsupervised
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
