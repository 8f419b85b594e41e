"""Real Crazyflies behind the vehicle host: the cflib links, the motion-capture feed,
``crazyflies.yaml``, and the CrazyflieFleet backend (flown by the firmware's own position
controller)."""
