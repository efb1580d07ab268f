"""A synthetic building over days that writes both survey apps' real formats.

Modules: :mod:`building` (layout, mesh, wall map), :mod:`radio` (APs and the propagation and
ageing model), :mod:`walker` (survey walks, camera poses, ARKit-like drift), :mod:`writers`
(WiFi CSV and MultiScan folders), :mod:`scenario` (``simulate_scenario``: dayNN/ folders with
truth/), :mod:`realism` (simulated vs real statistics), :mod:`demo` (``dungeon demo`` stages).
Open3D is imported lazily (only to build the raycasting scene).
"""
