"""Synthetic scans with ground truth: phantoms, tissue motion, RF speckle, a vibrating probe."""
