"""Scripted faults of ``feswarm run``: what a fault is (``spec``), how its applier says its
state (``telling``), the supervisor that kills, pauses and cuts (``script``), and the relay
that drops and delays an agent's messages (``relay``, over the links of ``relay_link``).

Nothing of the agents, the plant or the bridge knows of faults. Left outside this package:
``wire.Fault``, the message an applier says (one protocol, in feswarm.kernel.wire), and the
summary's ``FaultEvent`` (a record of the summary, with the summary in
feswarm.kernel.results).
"""
