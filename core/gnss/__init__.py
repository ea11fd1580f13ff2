"""GNSS baseline core: orbits, point positioning, double differences, the float filter, the
ambiguity search (``ambiguity/``), the fixed baseline, and the compass fixer built from them
(``fusion_params``, ``fix_records``, ``search_windows``, ``fixer``, ``engine``,
``ephemeris_state``). Pure computation, no I/O."""
