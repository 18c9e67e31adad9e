"""Recordings and plots shared by the batch simulator and the fleet: rerun (viz.rrd) and matplotlib (viz.plots).

Imports planner/ only, so sim_backend/ and fleet/ both build on it without importing each other.
"""
