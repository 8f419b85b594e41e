"""Which Crazyflie the bridge flies in rates mode, and the thrust map its firmware uses.

Rates mode sends a collective thrust as the firmware's 16-bit command, which the firmware
reads as a thrust in newtons through constants of its platform, its propellers and its
release. A wrong map flies the thesis' law with the wrong gain: 1.67x the intended thrust on
a 2.1 Brushless read with the 2.1's map. So the bridge reads the platform and the release
from the vehicle (feswarm.bridge.link: the platform service's device type name and firmware
version), takes the propellers from crazyflies.yaml (the firmware has no way to tell them),
and flies only a combination listed here; any other is refused before take-off, naming what
was found and what is supported.

Read in bitcraze/crazyflie-firmware at the tags named (facts: constants, not code):

- ``src/platform/interface/platform_defaults_cf2.h``: per motor THRUST_MIN, THRUST_MAX [N]
  and the cubic VMOTOR2THRUST0..3 (thrust [N] of the motor voltage) for the 2.1+ propellers
  (the default), the thrust-upgrade kit and the legacy propellers. Releases 2025.09,
  2025.09.1 and 2025.12: 2.1+ 0.02 / 0.1125 N, kit 0.03 / 0.1625 N, legacy 0.02 / 0.1125 N;
  from 2025.12.1 (commit b6127943, "Update min, max thrust and thrust2torque values"): 2.1+
  0.0128 / 0.12 N, kit 0.0192 / 0.18 N (new cubic), legacy 0.0128 / 0.12 N.
- ``src/platform/interface/platform_defaults_cf21bl.h``: the 2.1 Brushless, from 2025.12:
  0.0214 / 0.2 N (unless built with CONFIG_THRUST_BAT_COMPENSATION_MAX_THRUST); in 2025.09 its
  values are marked "TODO, value is for the thrust upgrade kit": not flown.
- ``src/drivers/src/motors.c`` at 2025.02 and older: no THRUST_MAX; a motor's value is read as
  a share of "60 grams" and compensated by a quadratic (+22 % thrust at hover against the 2.1+
  map). Those releases also lack the generic MANUAL setpoint with its per-packet rate flag
  (``crtp_commander_generic.c`` manualDecoder, from 2025.09, commit f45d6bc7), which rates
  mode sends: they are refused for rates mode.
- ``src/platform/src/platform_cf2.c``, ``platform_cf21bl.c``, ``platform_bolt.c``: the
  device type names ("Crazyflie 2.1", "Crazyflie 2.1 Brushless", "Crazyflie Bolt", ...);
  ``Kconfig`` MOTORS_REQUIRE_ARMING: the Brushless and the Bolt spin their motors only once
  armed (``supervisor.c``).
- ``tools/make/versionTemplate.py``: the firmware version is the release tag, followed by
  `` +N`` for a build N commits after it: such a build is refused unless the operator says
  which release's constants it carries (``--assume-firmware``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

#: crazyflies.yaml's propeller names (a feswarm key of a robot or robot type) and the
#: firmware's Kconfig choice each stands for.
PROPELLERS = {"2.1+": "CONFIG_CRAZYFLIE_21_PLUS", "thrust-upgrade-kit":
              "CONFIG_CRAZYFLIE_THRUST_UPGRADE_KIT", "legacy": "CONFIG_CRAZYFLIE_LEGACY_PROPELLERS"}
DEFAULT_PROPELLERS = "2.1+"
CF21, CF21BL = "Crazyflie 2.1", "Crazyflie 2.1 Brushless"
#: Platforms whose motors need an arming request (Kconfig MOTORS_REQUIRE_ARMING).
NEEDS_ARMING = (CF21BL, "Crazyflie Bolt", "Crazyflie Bolt 1.1")

_CUBIC_21PLUS = (-0.02476537915958403, 0.06523793527519485, -0.026792504967750107,
                 0.006776789303971145)
_CUBIC_KIT_2025 = (-0.03978221591250353, 0.10979738851226176, -0.05545304285403245,
                   0.016215002062640885)
_CUBIC_KIT = (0.006728127583707208, 0.01011557616217668, 0.010263198062061085,
              0.0028358638322392503)
_CUBIC_LEGACY = (-0.014830744918356092, 0.04724465241828281, -0.01847364358025878,
                 0.005960923942142)
_CUBIC_BRUSHLESS = (-0.014058926705279723, 0.04265273261724981, 0.0018327760144017432,
                    0.0020576974784587178)

OLD_RELEASES = ("2025.09", "2025.09.1", "2025.12")
NEW_RELEASES = ("2025.12.1", "2026.04", "2026.08")
#: Releases the firmware's repository tagged before 2025.09: known, and refused for rates.
LEGACY_RELEASES = ("2022.01", "2022.03", "2022.05", "2022.09", "2022.12", "2023.02",
                   "2023.06", "2023.07", "2023.11", "2024.10", "2024.10.1", "2024.10.2",
                   "2025.02")


@dataclass(frozen=True)
class ThrustMap:
    """How one firmware reads the 16-bit thrust: per motor ``value / 65535 * thrust_max_n``
    newtons, nothing below ``thrust_min_n`` (the compensation's floor: the motor stops), at
    most what the battery drives (the cubic ``vmotor2thrust`` at V_bat)."""

    platform: str
    propellers: str | None  # None: the platform has one (the Brushless)
    releases: tuple[str, ...]
    thrust_min_n: float  # per motor
    thrust_max_n: float  # per motor
    vmotor2thrust: tuple[float, float, float, float]

    @property
    def label(self) -> str:
        props = f", {self.propellers} propellers" if self.propellers else ""
        return f"{self.platform}{props}, firmware {self.releases[0]}" + (
            f"..{self.releases[-1]}" if len(self.releases) > 1 else "")


THRUST_MAPS = (
    ThrustMap(CF21, "2.1+", OLD_RELEASES, 0.02, 0.1125, _CUBIC_21PLUS),
    ThrustMap(CF21, "2.1+", NEW_RELEASES, 0.012817578393224994, 0.12, _CUBIC_21PLUS),
    ThrustMap(CF21, "thrust-upgrade-kit", OLD_RELEASES, 0.03, 0.1625, _CUBIC_KIT_2025),
    ThrustMap(CF21, "thrust-upgrade-kit", NEW_RELEASES, 0.01922636758983749, 0.18,
              _CUBIC_KIT),
    ThrustMap(CF21, "legacy", OLD_RELEASES, 0.02, 0.1125, _CUBIC_LEGACY),
    ThrustMap(CF21, "legacy", NEW_RELEASES, 0.012817578393224994, 0.12, _CUBIC_LEGACY),
    ThrustMap(CF21BL, None, ("2025.12", *NEW_RELEASES), 0.02136263065537499, 0.2,
              _CUBIC_BRUSHLESS),
)


@dataclass(frozen=True)
class Platform:
    """What a vehicle said of itself at connect (feswarm.bridge.link)."""

    device_type: str  # the platform service's device type name
    firmware: str  # the platform service's firmware version (the release tag [+N])
    protocol: int  # CRTP protocol version

    @property
    def needs_arming(self) -> bool:
        return self.device_type in NEEDS_ARMING


RELEASE = re.compile(r"^(\d{4}\.\d{2}(?:\.\d+)?)(?: \+(\d+))?$")


def supported() -> str:
    """The supported combinations, for messages."""
    return "; ".join(m.label for m in THRUST_MAPS)


def known_releases() -> list[str]:
    """Every release named here, oldest first."""
    out = {*LEGACY_RELEASES, *(r for m in THRUST_MAPS for r in m.releases)}
    return sorted(out, key=lambda r: tuple(int(x) for x in r.split(".")))


def release_of(firmware: str, assume: str | None = None) -> tuple[str | None, str | None]:
    """(the release whose constants the firmware carries, or None; why not, or None)."""
    if assume is not None:
        return assume, None
    m = RELEASE.match(firmware.strip())
    if m is None:
        return None, (f"firmware version {firmware!r} is not a release tag (a build off no "
                      "release: say which release it carries with --assume-firmware)")
    if m.group(2) is not None:
        return None, (f"firmware {firmware!r} is {m.group(2)} commits after release "
                      f"{m.group(1)}: its constants may differ (say which release it "
                      "carries with --assume-firmware)")
    return m.group(1), None


def thrust_map_for(platform: Platform, propellers: str, assume_firmware: str | None = None
                   ) -> ThrustMap | str:
    """The thrust map of this vehicle, or why rates mode cannot fly it (a sentence naming
    what was found and what is supported)."""
    release, why = release_of(platform.firmware, assume_firmware)
    if release is None:
        return why or f"firmware {platform.firmware!r}: no release read from it"
    if release in LEGACY_RELEASES:
        return (f"firmware {release} reads the thrust by its 60 g model and has no "
                "per-packet rate setpoint (both from 2025.09): update the firmware for rates "
                "mode (position mode flies it)")
    for m in THRUST_MAPS:
        if m.platform == platform.device_type and m.propellers in (None, propellers) and \
                release in m.releases:
            return m
    props = f" with {propellers} propellers" if platform.device_type == CF21 else ""
    return (f"no thrust map for {platform.device_type!r}{props} on firmware {release}; "
            f"supported: {supported()}")


def min_command_thrust_n(m: ThrustMap, margin: float = 2.0) -> float:
    """The least collective thrust [N] rates mode commands: ``margin`` times the
    compensation's per-motor floor on each motor. At the floor itself a motor stops instead
    of idling (motors.c), and the rate loop's differential takes a motor below the
    collective share: twice the floor leaves it one floor of room."""
    return 4 * margin * m.thrust_min_n
