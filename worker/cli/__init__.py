"""The `facecloning` command line: one sub-command per user-journey step (see `commands/`)."""
