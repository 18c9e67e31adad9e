"""The fleet, in wings that show its programs: `wire` (what hub and planners share on the bus), `hub` (the
manager process), `node` (one drone's planner process), `offline` (replay, replan, re-fly, sweeps) and `commands`
(the tello-fleet CLI, one module per subcommand)."""
