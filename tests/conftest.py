"""Set-up shared by every test module."""

import signal

# Ctrl-C at a terminal reaches a process whose SIGINT is not ignored. A test runner started in
# the background of a shell script has SIGINT ignored, and each child it starts would inherit
# that (an ignored signal survives exec, a handler does not): the Ctrl-C tests would then see
# their runs go on to the end. Python's own handler here gives every child the default.
signal.signal(signal.SIGINT, signal.default_int_handler)
