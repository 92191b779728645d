"""One module per `facecloning` sub-command; each defines `register(subparsers)`."""
