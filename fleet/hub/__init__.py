"""The fleet manager's process: hub of the bus, mocap in, the drone link, mission, failsafes, flight log,
console; and the lab config it flies."""
