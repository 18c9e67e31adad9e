"""Simulated worlds: robot dynamics, the batch simulator, and simulated Tellos that speak the SDK over UDP."""
