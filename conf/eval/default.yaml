# Evaluation: 10 deterministic episodes on seeds 10000.. (schema defaults).
