"""The one exception type that user-facing commands turn into a one-line message."""


class StructPriorError(ValueError):
    """Bad input (URDF, prior file, checkpoint, option): the message names the problem and the fix."""
