"""The base of every error that is the user's input or the rig's state, not a bug.

The command line prints these as one line naming what is wrong and exits
non-zero; anything else is a bug and keeps its traceback.
"""


class UserError(Exception):
    """Bad input (file, config, images) or a device fault, explained in one line."""
