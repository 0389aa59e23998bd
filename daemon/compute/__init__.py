"""Where batch work runs: this process, a local process pool, or a Dask distributed cluster."""
