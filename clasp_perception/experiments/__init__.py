"""Experiments: sweeps of methods over scenes and seeds (sweep), and their report (report, from the numbers of
statistics and the figures of figures; the data types in types)."""
