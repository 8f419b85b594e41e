"""The pre-flight certificate: each assumption of the thesis a scenario relies on, the number
that decides it, its margin, and pass or fail.

A ``Check`` is typed so that ``summary.json`` carries it and a test can name the assumption
and the number. The checks themselves are computed elsewhere: the game's in
``feswarm.kernel.assumptions``, the local controllers' in ``feswarm.control.assumptions``, the
sampled-data margin in ``feswarm.tools.sampled_data``.
"""

from __future__ import annotations

import math
import sys
from typing import Literal

import msgspec

from feswarm.kernel.exits import ExitStatus

#: How the value must relate to the limit; "info" reports a number and decides nothing.
Relation = Literal["<", "<=", ">", ">=", "info"]
#: Which part of the system a check is about.
Part = Literal["formation", "coverage", "plant", "sampled-data", "rates"]


class Check(msgspec.Struct, frozen=True, kw_only=True):
    part: Part
    assumption: str  # where the thesis states it: "Lemma 9", "Assumption 6 (i)", ...
    what: str  # the condition, in words
    value: float  # the number that decides it
    relation: Relation
    limit: float = math.nan  # what the value is held against (nan for "info")
    unit: str = ""
    detail: str = ""  # what failed, which vehicle, how it was measured

    @property
    def passed(self) -> bool | None:
        """True or False, or None for information only."""
        v, lim = self.value, self.limit
        if self.relation == "info":
            return None
        if math.isnan(v):
            return False
        return {"<": v < lim, "<=": v <= lim, ">": v > lim, ">=": v >= lim}[self.relation]

    @property
    def margin(self) -> float:
        """How far the value is inside its limit, in the check's unit (negative: outside)."""
        if self.relation == "info":
            return math.nan
        return self.limit - self.value if self.relation in ("<", "<=") else self.value - self.limit


class CheckResult(msgspec.Struct, frozen=True, kw_only=True):
    """A check as ``summary.json`` holds it, with its verdict (``passed`` None: information
    only); a number that is not finite (none for "info", a diverged sweep) is null."""

    part: str
    assumption: str
    what: str
    value: float | None
    relation: str
    limit: float | None
    unit: str
    margin: float | None
    passed: bool | None
    detail: str


class Certificate(msgspec.Struct, frozen=True, kw_only=True):
    scenario: str
    static_only: bool  # the sampled-data sweep was not run
    passed: bool  # no check failed
    checks: list[CheckResult]

    @property
    def failures(self) -> list[CheckResult]:
        return [c for c in self.checks if c.passed is False]


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def certificate(scenario: str, checks: list[Check], *, static_only: bool) -> Certificate:
    results = [CheckResult(part=c.part, assumption=c.assumption, what=c.what,
                           value=_finite(c.value), relation=c.relation,
                           limit=_finite(c.limit), unit=c.unit, margin=_finite(c.margin),
                           passed=c.passed, detail=c.detail) for c in checks]
    return Certificate(scenario=scenario, static_only=static_only,
                       passed=all(c.passed is not False for c in results), checks=results)


def _number(x: float | None, unit: str) -> str:
    if x is None:
        return "n/a"
    text = f"{x:.4g}"
    return f"{text} {unit}" if unit else text


def render(cert: Certificate) -> str:
    """The certificate as the terminal shows it: one line per check, then the verdict."""
    lines = [f"pre-flight certificate for `{cert.scenario}`"
             + (" (static checks only)" if cert.static_only else "")]
    part = None
    for c in cert.checks:
        if c.part != part:
            part = c.part
            lines.append(f"  {part}:")
        verdict = {True: "pass", False: "FAIL", None: "info"}[c.passed]
        if c.relation == "info":
            number = f"{_number(c.value, c.unit)}"
        else:
            number = (f"{_number(c.value, c.unit)} {c.relation} {_number(c.limit, c.unit)}, "
                      f"margin {_number(c.margin, c.unit)}")
        lines.append(f"    {verdict:4}  {c.assumption}: {c.what}: {number}")
        if c.detail:
            lines.append(f"          {c.detail}")
    fails = cert.failures
    lines.append("certificate: " + ("PASS" if not fails else
                                    f"FAIL ({len(fails)} of "
                                    f"{sum(c.passed is not None for c in cert.checks)} checks: "
                                    + "; ".join(c.assumption for c in fails) + ")"))
    return "\n".join(lines)


def refuse_failing(cert: Certificate, force: bool) -> int | None:
    """None to go on; else the exit status, the certificate printed with what to do."""
    if cert.passed:
        return None
    print(render(cert), file=sys.stderr)
    if force:
        print("feswarm: the certificate fails; going on because of --force", file=sys.stderr)
        return None
    print("feswarm: refused: the scenario fails its pre-flight certificate (above); fix the "
          "scenario, or give --force to fly it anyway", file=sys.stderr)
    return ExitStatus.CERTIFICATE
