"""One module per `tello-fleet` subcommand; each defines `register(subparsers)` and keeps heavy imports in its run function."""
