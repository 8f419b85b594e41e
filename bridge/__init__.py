"""Crazyflie bridge process (cflib): not implemented yet (issue 5)."""
