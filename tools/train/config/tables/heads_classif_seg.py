# The head ablation's Classif + Seg column.
w_size = 0.0
w_normal = 0.0
