name: lda-haufe
description: >-
  Haufe et al. 2011: mean amplitude of every channel in 12 consecutive 50 ms intervals of the 0.6 s window
  (after causal band-pass and decimation to 100 Hz), shrinkage LDA with equal class priors. The literature
  baseline.
citation: >-
  Haufe, Treder, Gugler, Sagebaum, Curio & Blankertz 2011, "EEG potentials predict upcoming emergency brakings
  during simulated driving", J Neural Eng 8:056001; Blankertz et al. 2011, NeuroImage 56:814.
steps:
  - name: IntervalMeans
    parameters: {n_intervals: 12}
  - name: LinearDiscriminantAnalysis
    parameters: {solver: lsqr, shrinkage: auto, priors: [0.5, 0.5]}
calibration: none
threshold: {method: far, far_per_min: 1.0}
inner_cv: {n_splits: 5}
