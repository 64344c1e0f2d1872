"""palum-batch data pipeline: BVH I/O, skeleton operations, features, Parquet datasets."""

__version__ = "0.1.0"
