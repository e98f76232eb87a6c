"""The one error root, as python-can's CanError: every error heli_hil reports to a user
(a mistake in a config, a flag, a file; a bus, board or session that fails) derives from
HeliError, with its message in one line. Console scripts catch HeliError and nothing
narrower (heli_hil.console.fail prints it). And the exit codes every console script ends
with (docs/service.md)."""

EXIT_SAFE = 0  # done; a run ended SAFE
EXIT_FAULT = 1  # a run ended in FAULT (or a result that is not what was asked)
EXIT_REFUSED = 2  # a user mistake, one line naming it: nothing armed, nothing written
EXIT_INTERNAL = 3  # a bug, after the rig was made safe
EXIT_STILL_DRIVEN = 4  # the rig still drives a motor after the service disarmed it


class HeliError(Exception):
    """Base of heli_hil's errors: the message is one line for the user."""
