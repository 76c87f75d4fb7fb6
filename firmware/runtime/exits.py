"""The firmware process's exit codes, the contract with whatever starts it (a robot's init system,
the bench): 0 it ran its ticks (or was stopped) cleanly."""

EXIT_STARTUP = 1  # start-up could not complete: a drive that will not enable, peers that never came, a port taken
EXIT_BAD_INPUT = 2  # the config file is not one this firmware reads (the message names the field)
EXIT_FAULT = 3  # it ran to the end in fault: a drive faulted or fell silent, and the wheels were stopped
