"""Small pure parsers every package of tello-fleet shares; it imports none of them."""
