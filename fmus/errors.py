"""The slaves' error."""


class FmuError(Exception):
    """A bad parameter value, input value or call sequence; the message names the variable."""
