"""Sweeps: many randomised runs of a task, on local processes or Dask."""
