"""Sweeps: many simulated surveys from one spec, in parallel on Dask (``palpate sweep``)."""
