"""Estimator service: bearing/inverse-depth EKF, active estimation and the feature list L."""
