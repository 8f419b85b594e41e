"""The shipped scenario files (``*.toml``), installed as package data of feswarm.scenarios."""
