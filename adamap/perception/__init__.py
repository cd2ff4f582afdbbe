"""Detectors, the Kalman tracker and the hybrid localizer."""
