"""The fleet: manager, per-drone planner processes, drone link, configuration and the tello-fleet CLI."""
