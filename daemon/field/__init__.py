"""The virtual field: plots with a known truth (design), their reference traces (traces), recorded
through the live daemon (live), and every estimator scored on the recordings (score)."""
