"""Mechanical parameters from tracked motion: derivative estimators, MSD identification
from a moving reference, and transfer-function elasticity."""
