"""What the hub and the planner processes share on the bus: sessions and access control, messages,
certificates, drone modes, the hub's beat. It imports neither the hub nor the node."""
