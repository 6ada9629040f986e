"""The one exception type for user mistakes (bad configuration, singular design)."""


class UserInputError(ValueError):
    """A configuration or design the user asked for cannot be used.

    The message is one line that says what is wrong and what is allowed; the command
    line prints it without a traceback and exits with status 2.
    """
