"""One module per `tello-fleet` subcommand.

Each defines `register(subparsers)` and keeps heavy imports in its run function.
"""
