//! Logistic calibration.
