"""Before take-off: each vehicle's platform read, crazyflies.yaml's firmware parameters set
and confirmed, in rates mode its thrust map chosen and the PID controller set (refused,
named, where it cannot be); then its pose must be updating and its battery charged; and just
before the take-off the vehicles that need it are armed.

Each vehicle waits on its own radio, not on the others': the steps that ask the vehicles run
one thread per vehicle (``each_in_parallel``), and one vehicle's failure spares the others.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from feswarm.bridge.crazyflies import CONTROLLERS, Robot
from feswarm.bridge.platforms import DEFAULT_PROPELLERS, thrust_map_for
from feswarm.bridge.rates import PID_CONTROLLER
from feswarm.bridge.vehicle import Vehicle

log = logging.getLogger("bridge")

PREFLIGHT_S = 2.0  # to see the pose updating and read the battery
POSE_SAMPLES_NEEDED = 5
PLATFORM_POSITION_S = 0.5  # position mode: how long the platform service is waited for


def each_in_parallel(fn: Callable[..., None], items: list[tuple], name: str) -> None:
    """``fn(*item)`` for every item, each on a thread of its own (named ``name-<first>``),
    all done on return: each vehicle waits on its own radio, not on the others'."""
    threads = [threading.Thread(target=fn, args=item, name=f"{name}-{item[0]}")
               for item in items]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def preflight_failure(samples: int, vbat: float | None, min_vbat: float) -> str | None:
    """Why a vehicle may not take off, or None."""
    if samples < POSE_SAMPLES_NEEDED:
        return f"pose not updating ({samples} samples in {PREFLIGHT_S:.0f} s)"
    if vbat is None:
        return "no battery reading"
    if vbat < min_vbat:
        return f"battery low: {vbat:.2f} V < {min_vbat:.2f} V"
    return None


def min_vbat(robot: Robot | None, floor: float) -> float:
    """The pre-flight battery bound: ``--min-vbat`` (``floor``), raised to the robot type's
    ``battery.voltage_critical``."""
    return max(floor, (robot.vbat_critical if robot is not None else None) or 0.0)


def ready_failure(v: Vehicle, floor: float) -> str | None:
    """Why ``v`` may not take off now (pose, battery), or None."""
    return preflight_failure(v.track.samples, v.track.vbat, min_vbat(v.robot, floor))


def wait_for_poses(vehicles: list[Vehicle]) -> None:
    """Until every vehicle has POSE_SAMPLES_NEEDED poses, at most PREFLIGHT_S."""
    deadline = time.monotonic() + PREFLIGHT_S
    while time.monotonic() < deadline and any(
            v.track.samples < POSE_SAMPLES_NEEDED for v in vehicles):
        time.sleep(0.05)  # polling cflib's log callbacks, bounded by the deadline


def prepare(vehicles: list[Vehicle], *, rates: bool, assume_firmware: str | None
            ) -> dict[str, str]:
    """Each vehicle prepared for this mode (``prepare_one``), in parallel: the refused
    ones (by id) and why."""
    refused: dict[str, str] = {}

    def one(ident: str, v: Vehicle) -> None:
        try:
            why = prepare_one(v, rates=rates, assume_firmware=assume_firmware)
        except Exception as e:  # noqa: BLE001 - one vehicle's failure spares the others
            why = f"preparing it failed: {type(e).__name__}: {e}"
        if why is not None:
            refused[ident] = why

    each_in_parallel(one, [(v.ident, v) for v in vehicles], "prepare")
    return refused


def prepare_one(v: Vehicle, *, rates: bool, assume_firmware: str | None) -> str | None:
    """Why vehicle ``v`` may not fly in this mode, or None (it is prepared): its platform
    read; crazyflies.yaml's firmware parameters; in rates mode its thrust map chosen and the
    PID controller set (feswarm.bridge.platforms, .rates)."""
    link, robot = v.link, v.robot
    platform = link.read_platform() if rates else link.read_platform(PLATFORM_POSITION_S)
    if isinstance(platform, str):
        if rates:
            return f"platform unknown: {platform}"
        log.warning("%s: %s; taken as a vehicle that needs no arming", v.label, platform)
        platform = None
    else:
        log.info("%s: %s, firmware %s, CRTP protocol %d", v.label, platform.device_type,
                 platform.firmware, platform.protocol)
    if not rates:
        v.prepared(platform)
        return set_firmware_params(v, rates=False)
    assert platform is not None
    props = robot.propellers if robot is not None else DEFAULT_PROPELLERS
    m = thrust_map_for(platform, props, assume_firmware)
    if isinstance(m, str):
        return m
    why = rates_controller_refusal(v)
    if why is None:
        why = set_firmware_params(v, rates=True)
    if why is not None:
        return why
    problems = link.param_problems(PID_CONTROLLER)
    if problems:
        return "; ".join(f"parameter `{name}`: {why}" for name, why in problems)
    before = link.param_value("stabilizer.controller")
    if not link.set_params(PID_CONTROLLER):
        return "stabilizer.controller = 1 (PID) not confirmed"
    v.prepared(platform, m, before)
    log.info("%s: rates mode: thrust map %s (%.4f N per motor at full scale, floor "
             "%.4f N); stabilizer.controller = 1 (PID) confirmed (was %s)", v.label,
             m.label, m.thrust_max_n, m.thrust_min_n, before)
    return None


def rates_controller_refusal(v: Vehicle) -> str | None:
    """Rates mode flies only under the PID: a robot whose crazyflies.yaml sets another
    controller of its own is refused, naming the field (one set by ``all`` is overridden,
    said in the log)."""
    ctl = v.robot.firmware_params.get("stabilizer.controller") if v.robot else None
    if ctl is None or int(ctl.value) == 1:
        return None
    name = CONTROLLERS.get(int(ctl.value), "unknown")
    if not ctl.source.startswith("all."):
        return (f"{ctl.source}: stabilizer.controller = {ctl.value:g} ({name}): rates mode "
                "flies only under the PID (1), whose rate loop flies rate setpoints as "
                "rates; drop the key for this robot or fly position mode")
    log.warning("%s: rates mode sets stabilizer.controller = 1 (PID) over %s's %g (%s)",
                v.label, ctl.source, ctl.value, name)
    return None


def set_firmware_params(v: Vehicle, *, rates: bool) -> str | None:
    """The robot's ``firmware_params`` (crazyflies.yaml), each value logged once the
    vehicle confirmed it; a name its TOC lacks, or no confirmation, refuses it. In rates
    mode ``stabilizer.controller`` is the rates mode's to set (``prepare_one``)."""
    params = dict(v.robot.firmware_params) if v.robot is not None else {}
    if rates:
        params.pop("stabilizer.controller", None)
    if not params:
        return None
    values = {k: p.value for k, p in params.items()}
    problems = v.link.param_problems(values)
    if problems:
        return "; ".join(f"firmware parameter `{name}` ({params[name].source}): {why}"
                         for name, why in problems)
    if not v.link.set_params(values):
        return "firmware parameters not confirmed"
    for k, p in params.items():
        log.info("%s: firmware parameter %s = %s set (%s), confirmed", v.label, k,
                 f"{p.value:g}", p.source)
    return None


def arm(vehicles: list[Vehicle]) -> dict[str, str]:
    """Arm the vehicles whose platform needs it, and wait until each can fly (the supervisor
    refuses a take-off before; in parallel): those that did not (by id), and why. The
    firmware disarms a vehicle armed and not flown within its timeout, so this is done just
    before the take-off."""
    why: dict[str, str | None] = {}

    def ready(ident: str, v: Vehicle) -> None:
        try:
            why[ident] = arm_one(v)
        except Exception as e:  # noqa: BLE001 - one vehicle's failure spares the others
            why[ident] = f"arming failed: {type(e).__name__}: {e}"

    each_in_parallel(ready, [(v.ident, v) for v in vehicles], "arm")
    return {i: w for i, w in why.items() if w is not None}


def arm_one(v: Vehicle) -> str | None:
    p = v.platform
    if p is not None and p.needs_arming:
        if not v.link.arm(True):
            return (f"not armed: the {p.device_type} needs an arming request, and its "
                    "supervisor did not confirm it")
        v.arming(True)
        log.info("%s: armed (%s)", v.ident, p.device_type)
        return None
    if v.link.can_fly() is False:
        return "its supervisor did not say it can fly within 1 s"
    return None
