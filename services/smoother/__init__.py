"""Skeleton smoothing: Holt's double exponential filter (pure core), its tuner and plots."""

from services.smoother.holt import HoltFilter, holt_series

__all__ = ["HoltFilter", "holt_series"]
