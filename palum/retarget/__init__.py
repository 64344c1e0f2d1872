"""Mass retargeting: the library entry point, the plan, the Dask worker, inference, foot locking and the copy baseline."""
