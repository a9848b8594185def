"""Experiments: sweeps of methods over scenes and seeds (sweep), and their report (report)."""
