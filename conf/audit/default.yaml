# Reward audit: 10 episodes per scripted strategy, loiterers land from step 720 (docs/model.md §3.2).
