"""GRF-based predictive flocking with dynamic pattern formation, as pure numpy (no I/O, no clocks)."""
