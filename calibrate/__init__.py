"""Gradient-based calibration of DEM micro-parameters against lab macro properties (to come)."""
