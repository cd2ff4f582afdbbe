"""The 3GPP TR 38.901 UMi channel model, per-message delays and schedulers."""
