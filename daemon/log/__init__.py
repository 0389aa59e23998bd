"""The MCAP log: topics and codecs, the crash-safe writer, the tolerant reader, batched input
reading, recovery."""
