"""Campaigns: many seeded sims over a grid and Latin-hypercube samples of ``--set`` keys, run on the local
cores or a Dask cluster through one code path, one Parquet row per run (``flightctl campaign``)."""
