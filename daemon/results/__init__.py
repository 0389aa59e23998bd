"""Results for breeders: plots.csv, results read back from a log, and a plot's figure."""
