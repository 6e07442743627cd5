# Default budget: 200k timesteps over 8 parallel flocks (schema defaults).
