# Starts and destinations uniform over the map, inside the margin (docs/model.md §2.6).
name: uniform
