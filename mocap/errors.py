"""The error type for bad input to the mocap package (an option, a packet field, a capture file).

mocap depends on nothing of the rest of tello-fleet but `common`; the CLI maps this error, like every
common.errors.InputError, to one line naming the culprit and exit code 2.
"""

from common.errors import InputError


class MocapInputError(InputError):
    """Bad input to mocap (an address, a version, a packet field, a capture); the message names the culprit."""
