"""Perception front end: RGBD frames → objects → per-object known-occupied / known-free grids."""
