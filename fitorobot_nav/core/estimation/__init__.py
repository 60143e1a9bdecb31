"""Estimation (issue 28): one Kalman core (kalman.py) and its filters -- the fused localiser
(fused.py, its sensors in fused_sensors.py), the signed slip filter (slip_filter.py) -- the book's
localisers and slip estimators, and the registry of localisers and slip sources (registry.py)."""
