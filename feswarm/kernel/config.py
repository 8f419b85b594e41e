"""What every configuration struct shares: strict decoding, and the error that names the
field."""

from __future__ import annotations

import msgspec


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the field."""


class Base(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Strict config struct: an unknown field (a typo) is an error, not silently ignored."""
