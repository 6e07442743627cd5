# Constant gains [5, 20, 1, 0.1, 0.25] (K_a K_s K_al K_c K_d) (schema defaults).
