# No-fly zones (docs/model.md §11.1): uniform starts and destinations, then 4 random circles
# of radius 5–12 m per episode, each 3 m clear of every start and destination.
name: nofly
count: 4            # circles per episode
radius: [5.0, 12.0] # [m]
clearance: 3.0      # [m]
