"""The one error root, as python-can's CanError: every error heli_hil reports to a user
(a mistake in a config, a flag, a file; a bus, board or session that fails) derives from
HeliError, with its message in one line. Console scripts catch HeliError and nothing
narrower (heli_hil.console.fail prints it)."""


class HeliError(Exception):
    """Base of heli_hil's errors: the message is one line for the user."""
