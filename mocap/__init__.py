"""OptiTrack NatNet: the wire codec, a client, and a fake server that stands in for Motive."""
