"""The pure pipeline: control events, plot tracking, peaks, the plot result and the sink protocol
(no I/O of its own)."""
