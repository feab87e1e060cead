"""Data in: bag logs, traverses, image descriptors, synthetic worlds and loaders for public data."""
