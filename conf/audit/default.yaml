# Reward audit: 10 episodes per scripted strategy, loiterers land from step 720 (SPEC §3.2).
