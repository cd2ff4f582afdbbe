"""Sensor sources: the built-in synthetic town and the OPV2V-format reader and writer."""
