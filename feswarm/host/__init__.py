"""The vehicle host: what every pose publisher does (setpoint intake, e-stop, liveliness,
start and end of a run, status) around a swappable fleet backend."""
