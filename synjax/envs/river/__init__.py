"""The River environment (spline geometry, world raster, pure-JAX camera). Work in progress."""
