# Every airborne step costs, landing stops the cost: arriving earlier is never worse (docs/model.md §3.2).
# Contact is priced: every step an airborne drone spends closer than env.collision_radius to
# another costs it reward.collision_penalty (1.0, the flocking weight: a contact never pays).
preset: delivery
