"""Errors for bad input that name what was wrong: the field (a config field, an argument, an
option) and why. The library names fields; the command-line layer prints them as flags."""

import re
from typing import Mapping, Optional


def flag_of(field: str, flags: Optional[Mapping[str, str]] = None) -> str:
    """The command-line flag of ``field``: ``flags[field]`` when given there, else ``--field-name``."""
    if flags and field in flags:
        return flags[field]
    return "--" + field.replace("_", "-")


class FieldError(ValueError):
    """Bad input in ``field`` (None: no one field), with the reason ``why``.

    ``str(e)`` reads ``field: why``. ``mentions`` are the other fields that ``why`` names, so that
    :meth:`as_flags` can print every one of them as a flag: each occurrence of the word, or only the
    ones written ``{name}`` where ``why`` has any (for a name that is also a plain word there).
    """

    def __init__(self, field: Optional[str], why: str, *mentions: str):
        self.field, self.why, self.mentions = field, why, tuple(mentions)
        plain = why
        for m in self.mentions:
            plain = plain.replace("{" + m + "}", m)
        super().__init__(plain if field is None else f"{field}: {plain}")

    def as_flags(self, flags: Optional[Mapping[str, str]] = None) -> str:
        """The message with the field and every mentioned field written as command-line flags."""
        text = self.why
        for m in sorted(set(self.mentions), key=len, reverse=True):
            if "{" + m + "}" in text:
                text = text.replace("{" + m + "}", flag_of(m, flags))
            else:
                text = re.sub(rf"(?<![\w-]){re.escape(m)}(?![\w-])", flag_of(m, flags), text)
        return text if self.field is None else f"{flag_of(self.field, flags)}: {text}"
