# The head ablation's Classif + Normal column.
w_seg = 0.0
w_size = 0.0
