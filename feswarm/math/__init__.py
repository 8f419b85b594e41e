"""The numerics of the thesis, pure functions over numpy arrays: Voronoi cells, the demand
density and its cell moments, the box-ball projection, the formation graph and optimum."""
