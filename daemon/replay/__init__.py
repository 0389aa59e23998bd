"""Reprocessing of recorded sessions through the live pipeline, and a recording played back as
live sources."""
