"""The protocol's core: errors, the grid kernel and its one step transition, tracks as frozen
data with their behaviour, typed specs, input bounds, the entry-point registry. Imports nothing
else of agl-bench.
"""
