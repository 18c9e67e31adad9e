"""Tools that work on what a flight or a batch run recorded: replay, replan, re-fly in the simulator, sweeps."""
