"""The one exception type users see. Its message is a single line naming the file, field or value at fault."""


class PackmjError(ValueError):
    """Bad input or an unusable result. The CLI prints ``packmj: error: <message>`` and exits with code 2."""
