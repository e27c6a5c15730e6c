"""Sweeps: trials over named settings × recordings, run in-process or on Dask distributed.

:mod:`~pluto.sweep.spec` reads a TOML sweep spec into trials (grid or seeded
random samples, validated against the settings dataclasses);
:mod:`~pluto.sweep.kinds` is the seam of what a trial does (``detector``,
``train``, ``sim``); :mod:`~pluto.sweep.engine` runs the trials in-process or
on a Dask cluster and streams rows into :mod:`~pluto.sweep.table`.
"""
