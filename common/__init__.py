"""Small pure helpers every package of tello-fleet shares (parsers, kernel arguments); it imports none of them."""
