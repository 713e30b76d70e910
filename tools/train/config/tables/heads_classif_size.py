# The head ablation's Classif + Size column.
w_seg = 0.0
w_normal = 0.0
