# All drones start in one region and fly to a region on the far side of the map.
name: corridor
spread: 0.15  # region size [fraction of map side]
