# The head ablation's Classif column: only the class head trained (a loss weight of 0 turns a head off).
w_seg = 0.0
w_size = 0.0
w_normal = 0.0
