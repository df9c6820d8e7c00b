"""The exit statuses the commands share (`wsvdcurate run --help` says what each means), in a
module of their own so that a command reading an OUT needs nothing of the pipeline for them."""

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
