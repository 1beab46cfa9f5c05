name: riemann-xdawn-ts
description: >-
  Xdawn spatial filters and ERP covariances (OAS shrinkage), tangent-space projection, class-balanced logistic
  regression: the MOABB / pyRiemann standard pipeline for ERPs.
citation: >-
  Barachant & Congedo 2014, "A Plug&Play P300 BCI Using Information Geometry", arXiv:1409.0107;
  Jayaram & Barachant 2018, "MOABB", J Neural Eng 15:066011.
steps:
  # Xdawn's channel covariance is OAS-shrunk (MOABB uses SCM): after the common average reference the channels
  # have rank n - 1, and SCM's singular matrix cannot be inverted by Xdawn's generalised eigenproblem.
  - name: XdawnCovariances
    parameters: {nfilter: 4, estimator: oas, xdawn_estimator: oas}
  - name: TangentSpace
    parameters: {metric: riemann}
  - name: LogisticRegression
    parameters: {C: 1.0, class_weight: balanced, max_iter: 1000}
# unsupervised: re-centre each subject's covariances at its own mean (cross-subject use); scoring a new subject
# then needs some of its unlabelled windows (ModelBundle.set_reference).
recentering: none
calibration: none
# One false alarm per minute of normal driving: with an emergency every ~30 s, at most one alarm in three is
# false, while Youden's point on these class-balanced scores typically sits at 5-15 % false positives
# (6-18 alarms per minute on the 0.5 s normal-driving grid).
threshold: {method: far, far_per_min: 1.0}
inner_cv: {n_splits: 5}
