"""One drone's planner process: its inputs from the bus, the plan, rc out to its drone. It never imports the hub."""
