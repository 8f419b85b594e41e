"""Per-UAV agent process and the equilibrium-seeking algorithms it runs."""
