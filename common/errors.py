"""The one error type for bad input anywhere in tello-fleet; the CLI turns it into a one-line message and exit 2."""


class InputError(ValueError):
    """Bad user input (a parameter, a shape, a config key, a packet field); the message names the culprit."""
