# A windy world (docs/model.md §11.2): a prevailing westerly of 2 m/s² (a headwind for every
# trip eastwards, a tailwind for every trip westwards) with Ornstein–Uhlenbeck gusts of
# σ = 1.5 m/s² and τ = 5 s. The drones do not sense it (env.obs.wind=true lets them).
wind:
  mean: [-2.0, 0.0]   # [m/s²]
  gust_std: 1.5       # [m/s²]
  tau: 5.0            # [s]
