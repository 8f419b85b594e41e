"""The bounded numbers that the wire messages and the configuration structs share.

A bound is part of a type: msgspec's decoder rejects a value outside it (and NaN, since
every comparison with NaN is false), so a process never sees one. Two coordinates with two
bounds are two types with two names: ``Coord`` of the wire (anything a flying region on
Earth's surface holds), ``Pos`` of a scenario file (a laboratory's flying region).
"""

from __future__ import annotations

from typing import Annotated

import msgspec

#: A coordinate on the wire [m]. The bound rejects NaN and inf (every comparison with NaN is
#: false) and anything no flying region on Earth's surface would hold.
Coord = Annotated[float, msgspec.Meta(ge=-1e4, le=1e4)]
#: A point or a vector on the wire [m].
Vec3 = tuple[Coord, Coord, Coord]

#: A coordinate of a scenario file [m]: its flying region and everything inside it.
Pos = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]
#: A point of a scenario file [m]: a corner of the region, a start, a keyframe's mean.
PosVec3 = tuple[Pos, Pos, Pos]

#: A positive configured quantity; the upper bound keeps it finite (inf would pass ``gt``).
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
NonNeg = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
