"""The project's one exception for mistakes a user can fix, and the words its faces give names.

Every function that checks user input raises :class:`InputError` with a message that says what
is wrong and how to fix it. The core names a parameter by its field of
:class:`~napari_mems_kin.config.parameters.Parameters` in braces (``{k}``, ``{device_roi}``), and
an option of a face in the same way (``{out}``, ``{force}``); it never speaks in flags or
widget labels. Each face words the names: the command line as its flags (``--k``), napari as
the control's label and tab (``'threshold k' (Detect)``), the Python API (``str(error)``) as the
names themselves. The command line prints the message as one line on stderr and exits 2; the
widgets show it as a napari notification.

Notes written into a result (``Result.messages``) use the same braces; :func:`worded` renders
any such text.
"""

from __future__ import annotations

import re
from collections.abc import Callable

#: A name in braces: a field of Parameters or a face's option (lower case, digits, underscores).
NAME = re.compile(r"\{([a-z][a-z0-9_]*)\}")


def names_in(text: str) -> tuple[str, ...]:
    """The names ``text`` gives in braces, in order, each once."""
    return tuple(dict.fromkeys(NAME.findall(text)))


def worded(text: str, words: Callable[[str], str | None] | None = None) -> str:
    """``text`` with each ``{name}`` replaced by ``words(name)`` (the name itself where ``words``
    is not given or gives None)."""
    if words is None:
        return NAME.sub(lambda match: match.group(1), text)
    return NAME.sub(lambda match: words(match.group(1)) or match.group(1), text)


class InputError(ValueError):
    """A parameter or an input file that cannot be used as given.

    The message is a single sentence meant for the user: what is wrong, and what to do instead.
    The parameters it names are in braces (see the module's notes); ``str(error)`` gives them
    by their names, :meth:`worded` in a face's words.

    Attributes
    ----------
    template : str
        The message with its names in braces.
    parameters : tuple of str
        The names the message gives, in order.
    parameter : str or None
        The parameter (or option) to change: the one given as ``parameter`` (a message about
        a value, ``k = 'abc': expected ...``, names it as it is), else the first in braces.
    """

    def __init__(self, message: str, parameter: str | None = None) -> None:
        super().__init__(message)
        self.template = message
        self._parameter = parameter

    @property
    def parameters(self) -> tuple[str, ...]:
        named = names_in(self.template)
        given = (self._parameter,) if self._parameter and self._parameter not in named else ()
        return given + named

    @property
    def parameter(self) -> str | None:
        return self.parameters[0] if self.parameters else None

    def worded(self, words: Callable[[str], str | None] | None = None) -> str:
        """The message with each name in ``words`` (see :func:`worded`)."""
        return worded(self.template, words)

    def __str__(self) -> str:
        return self.worded()
