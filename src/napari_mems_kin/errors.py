"""The project's one exception for mistakes a user can fix.

Every function that checks user input raises :class:`InputError` with a message that says what
is wrong and how to fix it. The command line turns it into one line on stderr and exit status 2;
the widgets turn it into a napari notification.
"""


class InputError(ValueError):
    """A parameter or an input file that cannot be used as given.

    The message is a single sentence meant for the user: what is wrong, and what to do instead.
    """
