"""GNSS baseline core: orbits, point positioning, double differences, the float filter, the
ambiguity search (``ambiguity/``) and the fixed baseline. Pure computation, no I/O."""
