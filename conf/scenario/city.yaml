# City blocks (docs/model.md §11.1): 3 × 3 equal blocks filling the map inside the margin,
# streets 12 m wide between them; starts and destinations in the streets, 3 m from a block.
name: city
blocks: [3, 3]
street: 12.0        # [m]
clearance: 3.0      # [m]
