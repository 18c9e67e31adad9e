"""The Tello SDK 2.0 wire format, shared by the real link (fleet/) and the simulated drone (sim_backend/)."""
