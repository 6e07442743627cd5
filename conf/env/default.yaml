# The default world (docs/model.md §9.1): 9 drones on a 100 m × 100 m map, all schema defaults.
