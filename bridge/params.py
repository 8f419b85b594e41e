"""Firmware parameter values as the vehicle holds them: each value checked against the
parameter's type in the vehicle's TOC before it is written (feswarm.bridge.link), and the
value read back compared as the type holds it."""

from __future__ import annotations

import struct

#: cflib's parameter struct types (ParamTocElement.types) by name, for messages.
PARAM_TYPES = {"<B": "uint8", "<H": "uint16", "<L": "uint32", "<Q": "uint64", "<b": "int8",
               "<h": "int16", "<i": "int32", "<q": "int64", "<e": "FP16", "<f": "float",
               "<d": "double"}


def held_value(pytype: str, value: float) -> str:
    """``value`` as a parameter of struct type ``pytype`` holds it, as cflib reports it
    (``str`` of the unpacked value: a float32 ``1e-3`` reads back 0.0010000000474974513)."""
    v = float(value) if pytype in ("<f", "<d", "<e") else int(value)
    return str(struct.unpack(pytype, struct.pack(pytype, v))[0])


def param_value_problem(pytype: str | None, read_only: bool, value: float) -> str | None:
    """Why ``value`` cannot be written to a parameter of struct type ``pytype`` (None: not
    in the TOC), or None."""
    if pytype is None:
        return "not in the vehicle's parameter TOC"
    if read_only:
        return "read-only on the vehicle"
    if pytype not in ("<f", "<d", "<e") and float(value) != int(value):
        return f"{value} is not an integer (the vehicle's type is {PARAM_TYPES[pytype]})"
    try:
        held_value(pytype, value)
    except (struct.error, OverflowError):
        return f"{value} is out of range of the vehicle's type ({PARAM_TYPES[pytype]})"
    return None
