"""The planner's name for the project's one bad-input error (common.errors.InputError)."""

from common.errors import InputError

__all__ = ["InputError"]
