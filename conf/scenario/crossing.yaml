# Two groups fly through each other: starts and destinations in opposite regions of the map.
name: crossing
spread: 0.15  # region size [fraction of map side]
