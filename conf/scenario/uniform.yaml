# Starts and destinations uniform over the map, inside the margin (SPEC §2.6).
name: uniform
