"""Reading and writing recorded logs (format v1, TUM RGB-D) and atomic output helpers."""
