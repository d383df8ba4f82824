"""Training data: the HDF5 shard format, ground-truth flow, augmentation and torch datasets."""
