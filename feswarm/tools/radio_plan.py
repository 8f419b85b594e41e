"""``feswarm radio-plan crazyflies.yaml --radios N``: which Crazyradio flies which vehicle.

Reads Crazyswarm2's ``crazyflies.yaml`` with the bridge's reader (feswarm.bridge.crazyflies:
the same checks, errors naming the field), groups the enabled robots by their URI's channel,
packs them onto N dongles (feswarm.bridge.radio_plan: balanced, fewest channel switches) and
prints per dongle its vehicles, channels and the per-vehicle setpoint and log rates the cost
model predicts at ``--hz`` in ``--mode`` (constants: the stand-in Crazyradio's timings,
bitcraze/crazyradio2-firmware #9, which bench/bench_radio.py measures through cflib's radio
driver). With ``--out DIR``: one crazyflies.yaml per bridge process (the file's own keys
kept, its robots those of one dongle, their URIs rewritten to that dongle's index) and the
command lines that start them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

import yaml

from feswarm.bridge.crazyflies import parse_crazyflies
from feswarm.bridge.radio_plan import (
    MODES,
    CostModel,
    Dongle,
    RadioPlanError,
    Vehicle,
    parse_radio_uri,
    plan_radios,
    predict,
)
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.scenario import ScenarioError

SERVED = 0.95  # a dongle carries its vehicles when the predicted rates reach 95 % of --hz


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("crazyflies", help="Crazyswarm2's crazyflies.yaml")
    p.add_argument("--radios", type=int, required=True, help="Crazyradios to plan for")
    p.add_argument("--hz", type=float, default=100.0,
                   help="setpoint and log rate per vehicle (default 100)")
    p.add_argument("--mode", choices=MODES, default="position",
                   help="the bridge's mode: the packets each vehicle needs (default position)")
    p.add_argument("--out", help="write one crazyflies.yaml per bridge process here")
    p.add_argument("--scenario", help="put --scenario NAME in the printed command lines")
    p.add_argument("--setup-ms", type=float, default=CostModel.setup_s * 1e3,
                   help="the cost model's USB setup (default 2.5)")
    p.add_argument("--bulk-ms", type=float, default=CostModel.bulk_s * 1e3,
                   help="the cost model's bulk transfer (default 0.7)")
    p.add_argument("--host-ms", type=float, default=CostModel.host_s * 1e3,
                   help="the host's own cost per transfer (default: as bench/bench_radio.py "
                        "measured)")


def read_doc(path: Path):
    try:
        return yaml.safe_load(path.read_text())
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: not valid YAML: {e}") from None


def vehicles_of(doc, src: str) -> list[Vehicle]:
    """The enabled, flyable robots of a loaded crazyflies.yaml, read by the bridge's reader
    (every robot flying the id of its own name: no scenario is involved in a radio plan)."""
    names = list(doc["robots"]) if isinstance(doc, dict) and isinstance(
        doc.get("robots"), dict) else []
    everyone = SimpleNamespace(name="radio-plan", ids=names)
    robots = parse_crazyflies(doc, everyone, src=src).robots  # type: ignore[arg-type]
    return [Vehicle(r.name or r.id, parse_radio_uri(r.uri, f"robots.{r.name or r.id}.uri"))
            for r in robots]


def describe(d: Dongle, rates, hz: float) -> str:
    chans = ", ".join(f"{c} ({dr})" for c, dr in d.channels)
    names = " ".join(v.name for v in d.vehicles)
    ok = min(rates.setpoint_hz, rates.log_hz) >= SERVED * hz
    return (f"radio://{d.index}: {len(d.vehicles)} vehicle(s) on channel(s) {chans}: {names}\n"
            f"    predicted per vehicle: setpoints {rates.setpoint_hz:.1f} Hz, log "
            f"{rates.log_hz:.1f} Hz ({rates.transfers_hz:.0f} transfers/s each, "
            f"{rates.transfer_s * 1e3:.2f} ms per transfer)"
            + ("" if ok else f"\n    under {SERVED:.0%} of {hz:g} Hz: more radios, or fewer "
                             f"vehicles on this one"))


def write_files(doc: dict, plan: list[Dongle], out: Path) -> list[tuple[Dongle, Path]]:
    """One crazyflies.yaml per non-empty dongle: the file's keys, that dongle's robots with
    their URIs on ``radio://<index>``."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for d in plan:
        if not d.vehicles:
            continue
        part = {k: v for k, v in doc.items() if k != "robots"}
        part["robots"] = {}
        for v in d.vehicles:
            robot = dict(doc["robots"][v.name])
            robot["uri"] = v.uri.with_dongle(d.index)
            part["robots"][v.name] = robot
        path = out / f"crazyflies-radio{d.index}.yaml"
        path.write_text(f"# feswarm radio-plan: the robots of radio://{d.index}\n"
                        + yaml.safe_dump(part, sort_keys=False))
        written.append((d, path))
    return written


def main(args: argparse.Namespace) -> int:
    path = Path(args.crazyflies)
    try:
        model = CostModel(setup_s=args.setup_ms * 1e-3, bulk_s=args.bulk_ms * 1e-3,
                          host_s=args.host_ms * 1e-3)
        doc = read_doc(path)
        vehicles = vehicles_of(doc, str(path))
        plan = plan_radios(vehicles, args.radios)
        predicted = {d.index: predict(d.group_sizes(), hz=args.hz, mode=args.mode, model=model)
                     for d in plan if d.vehicles}
    except RadioPlanError as e:
        print(f"feswarm radio-plan: {path}: {e}", file=sys.stderr)
        return ExitStatus.CONFIG
    print(f"{len(vehicles)} vehicle(s) on {args.radios} Crazyradio(s), {args.mode} mode at "
          f"{args.hz:g} Hz; cost model: setup {model.setup_s * 1e3:g} ms, transfer "
          f"{model.bulk_s * 1e3:g} ms + host {model.host_s * 1e3:g} ms per packet "
          f"(crazyradio2-firmware #9; bench/bench_radio.py measures them)")
    for d in plan:
        if d.vehicles:
            print(describe(d, predicted[d.index], args.hz))
        else:
            print(f"radio://{d.index}: no vehicle")
    short = [d.index for d in plan if d.vehicles and min(
        predicted[d.index].setpoint_hz, predicted[d.index].log_hz) < SERVED * args.hz]
    if short:
        print(f"not carried at {args.hz:g} Hz: radio://{', radio://'.join(map(str, short))}")
    if args.out:
        print(f"bridge processes (one per Crazyradio; files in {args.out}):")
        for d, f in write_files(doc, plan, Path(args.out)):
            scenario = f" --scenario {args.scenario}" if args.scenario else ""
            mode = f" --mode {args.mode}" if args.mode != "position" else ""
            print(f"  feswarm bridge{scenario} --crazyflies {f} --id bridge-radio{d.index}"
                  f"{mode}")
    return ExitStatus.SUCCESS
