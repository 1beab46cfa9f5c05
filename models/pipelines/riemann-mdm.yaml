name: riemann-mdm
description: >-
  Xdawn ERP covariances (OAS shrinkage) classified by minimum distance to the Riemannian class means; MDM's
  softmax-of-distances scores are Platt-calibrated on inner folds.
citation: >-
  Barachant, Bonnet, Congedo & Jutten 2012, "Multiclass Brain-Computer Interface Classification by Riemannian
  Geometry", IEEE TBME 59:920; Congedo, Barachant & Bhatia 2017, Brain-Computer Interfaces 4:155.
steps:
  # Xdawn's channel covariance is OAS-shrunk (MOABB uses SCM): after the common average reference the channels
  # have rank n - 1, and SCM's singular matrix cannot be inverted by Xdawn's generalised eigenproblem.
  - name: XdawnCovariances
    parameters: {nfilter: 4, estimator: oas, xdawn_estimator: oas}
  - name: MDM
    parameters: {metric: riemann}
recentering: none
# MDM is prior-free (one mean per class), but its probabilities have an arbitrary scale.
calibration: sigmoid
threshold: {method: far, far_per_min: 1.0}
inner_cv: {n_splits: 5}
