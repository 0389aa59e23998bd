"""The acquisition daemon: pipeline, peak detection, plots, MCAP logging, CSV export, CLI, systemd glue."""
