"""Private helpers shared by the library: input validation, sparse patterns,
small linear algebra and the optional numba loader.  Not public API."""
