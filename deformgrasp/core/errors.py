"""`BadInput`: the one exception for "this object cannot be processed because of what it is".

Any layer raises it (a mesh file that is not a mesh, a row that is not a closed solid); the
engine turns it, like any exception, into an `errors` row whose message is the exception's
text, so the text must name the thing that was wrong in words a user can act on.
"""


class BadInput(ValueError):
    """The object cannot be processed because of what it is; the message names what is wrong."""
