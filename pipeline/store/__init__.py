"""Datasets and results on disk: discovering files, ingest (plan, notes, skeleton rows), Parquet shards, the dataset and results readers, targets, BVH export, variants, Dask setup, progress."""
