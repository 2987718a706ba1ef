"""Studies: random scenarios, stress runs over parameter grids (local or on Dask) and the
audit of a trace against the paper's claims."""
